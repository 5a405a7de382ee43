"""What :class:`~fcra_sim.hardware.can_arm.CanArm` sets in its nodes by SDO: their
configuration at connect, the drives' enable, and their stop at disconnect (also the end of
a connect that failed).

Everything by confirmed SDO (:class:`~fcra_sim.hardware.sdo.SdoAccess`), read before write,
in the order of docs/hardware.md ("The cycle"): every drive's identity (0x1000, 0x1018)
against the config (else the EDS) and its statusword (0x6041), before anything is written:
each drive found in QUICK STOP ACTIVE or FAULT is reported by name, drives in FAULT are an
error naming their error codes unless ``reset_faults``; then per drive the heartbeat
producer (0x1017), from which moment the watchdog watches the node; what the drive does
alone when the PC dies (0x6007, 0x1029:01, 0x1016:01) and how it stops (0x605A, 0x6083 /
0x6084 / 0x6085), all read back; profile velocity mode (0x6502 must support it, 0x6060 = 3)
at target velocity 0; the PDO mapping, each PDO's COB-ID read first so the node's bit 30
(no RTR) is kept. The board: identity, heartbeat, its counts per revolution (0x2002), its
TPDOs. The controlword is written here only, by SDO, when the PC means a state change: the
enable (and a fault reset) at connect, the quick stop at disconnect.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import canopen
import numpy as np
from canopen.pdo import PdoBase
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from fcra_sim.arm import ArmError
from fcra_sim.hardware import od
from fcra_sim.hardware.hw_config import HwConfig
from fcra_sim.hardware.sdo import SdoAccess
from fcra_sim.hardware.sync_cycle import SyncCycle
from fcra_sim.hardware.timebase import Timebase
from fcra_sim.hardware.watchdog import Watchdog

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT = 1.0
"""Seconds at connect for the first sample, and for the drives to change state."""
STATE_POLL = 0.002
"""Seconds between statusword reads while a drive changes state."""
STANDSTILL = 0.05
"""rad/s: a drive whose velocity actual is below this stands still (disconnect)."""


class NodeSetup:
    """The SDO side of one session of the arm of ``hw``.

    Args:
        hw: the hardware config.
        sdo: SDO access to its nodes.
        cycle: the session's SYNC cycle (the drives' statuswords, enabled, the fault).
        watchdog: told when a node's heartbeat is switched on.
        timebase: the clock and sleep of the waits.
        reset_faults: reset a drive found in FAULT (after reporting it); else an error.

    Attributes:
        identities: node id -> (device type, vendor-ID, product code, revision, serial).
        found_stopped: (node id, state, statusword and error code) of each drive found in
            QUICK STOP ACTIVE or FAULT at connect.
        faults_reset: (node id, error) of each drive reset.
        commanded: ids of the drives the enable sent a controlword to (the drives a failed
            connect must stop).
    """

    def __init__(
        self,
        hw: HwConfig,
        sdo: SdoAccess,
        cycle: SyncCycle,
        watchdog: Watchdog,
        timebase: Timebase,
        reset_faults: bool,
    ):
        self.hw = hw
        self.sdo = sdo
        self.cycle = cycle
        self.watchdog = watchdog
        self._clock = timebase.now
        self._sleep = timebase.sleep
        self.reset_faults = reset_faults
        self.identities: dict[int, tuple[int, ...]] = {}
        self.found_stopped: list[tuple[int, str]] = []
        self.faults_reset: list[tuple[int, str]] = []
        self.commanded: set[int] = set()
        self._consuming: set[int] = set()
        self._faulted: dict[int, str] = {}

    # -- connect ------------------------------------------------------------------------
    def survey_drives(self, drives: list[canopen.RemoteNode]) -> None:
        """Each drive's identity and CiA 402 state, before anything is written. Every drive
        in QUICK STOP ACTIVE or FAULT is reported by name (a warning, :attr:`found_stopped`):
        it may be an emergency stop still pressed. Drives in FAULT are one error naming each
        one's error code, unless ``reset_faults``."""
        sdo = self.sdo
        for node in drives:
            self._check_identity(node, "drives")
            state = self._wait_state(node, lambda s: s != od.FAULT_REACTION_ACTIVE)
            if state not in (od.QUICK_STOP_ACTIVE, od.FAULT):
                continue
            found = f"{state} (statusword 0x{self.cycle.statusword[node.id]:04X})"
            if state == od.FAULT:
                self._faulted[node.id] = sdo.fault_reason(node)
                found += f", error code {self._faulted[node.id]}"
            self.found_stopped.append((node.id, found))
        if self.found_stopped:
            logger.warning(
                "CanArm connect found %s; a quick stop may be an emergency stop still pressed",
                "; ".join(f"{sdo.name(i)} in {found}" for i, found in self.found_stopped),
            )
        if self._faulted and not self.reset_faults:
            raise ArmError(
                "CanArm: "
                + "; ".join(
                    f"{sdo.name(i)} is in FAULT: error code {reason}"
                    for i, reason in self._faulted.items()
                )
                + ". Find and remove the cause, then connect with reset_faults=True "
                "(--reset-faults)"
            )

    def configure_drive(self, node: canopen.RemoteNode, motor: int) -> None:
        """Drive ``node`` of ``motor``, surveyed and pre-operational: the fault reset of a
        drive found in FAULT, heartbeat, the safe-stop settings, profile velocity mode, its
        PDOs (RPDO1 on receipt, TPDO1 on SYNC, TPDO2 on change)."""
        sdo = self.sdo
        if node.id in self._faulted:
            self._reset_fault(node, self._faulted[node.id])
        self._watch_node(node)
        safety, drives, hb = self.hw.safety, self.hw.drives, self.hw.heartbeat
        for entry, value in (
            (od.ABORT_CONNECTION_OPTION, safety.abort_connection_option),
            (od.COMMUNICATION_ERROR, safety.communication_error),
            (od.QUICK_STOP_OPTION, safety.quick_stop_option),
            (od.PROFILE_ACCELERATION, drives.ramp_units("acceleration")[motor]),
            (od.PROFILE_DECELERATION, drives.ramp_units("deceleration")[motor]),
            (od.QUICK_STOP_DECELERATION, drives.ramp_units("quick_stop_deceleration")[motor]),
        ):
            sdo.set_checked(node, entry, value)
        consumer = (hb.pc_node_id << 16) | round(hb.drive_consumer_time * 1000)
        if sdo.get(node, od.HEARTBEAT_CONSUMER_1) not in (0, consumer):
            sdo.set(node, od.HEARTBEAT_CONSUMER_1, 0)  # CiA 301: off before a change
        sdo.set_checked(node, od.HEARTBEAT_CONSUMER_1, consumer)
        self._consuming.add(node.id)
        modes = sdo.get(node, od.SUPPORTED_DRIVE_MODES)
        if not modes & od.PROFILE_VELOCITY_SUPPORTED:
            raise ArmError(
                f"CanArm: {sdo.name(node.id)} does not support profile velocity mode "
                f"({od.SUPPORTED_DRIVE_MODES} = 0x{modes:08X})"
            )
        sdo.set(node, od.TARGET_VELOCITY, 0)
        sdo.set_checked(node, od.MODES_OF_OPERATION, od.PROFILE_VELOCITY_MODE)
        self._map(node, node.rpdo, "RPDO", [[od.TARGET_VELOCITY]], [255])
        tpdos = [
            [od.POSITION_ACTUAL, od.VELOCITY_ACTUAL],
            [od.STATUSWORD, od.MODES_OF_OPERATION_DISPLAY],
        ]
        self._map(node, node.tpdo, "TPDO", tpdos, [1, 255])

    def configure_board(self, node: canopen.RemoteNode) -> list[list[int]]:
        """The joint-encoder board, pre-operational: identity, heartbeat, counts per
        revolution, its TPDOs on SYNC. Returns the joint indices of each angle TPDO (two per
        PDO); the encoder status comes in the TPDO after them."""
        cfg, sdo, n_joints = self.hw.joint_encoders, self.sdo, self.hw.n_joints
        self._check_identity(node, "joint_encoders")
        self._watch_node(node)
        board_counts = sdo.get(node, od.Entry(0x2002, 0, "encoder counts per revolution"))
        if board_counts != cfg.counts_per_rev:
            raise ArmError(
                f"CanArm: {sdo.name(node.id)} reports {board_counts} counts per revolution "
                f"(0x2002), {self.hw.source} says joint_encoders.counts_per_rev = "
                f"{cfg.counts_per_rev}"
            )
        available = sdo.get(node, od.Entry(0x2000, 0, "number of joint angles"))
        if available < n_joints:
            raise ArmError(
                f"CanArm: {sdo.name(node.id)} has {available} joint angles, the arm needs "
                f"{n_joints}"
            )
        pairs = [list(range(k, min(k + 2, n_joints))) for k in range(0, n_joints, 2)]
        layout = [[od.Entry(0x2000, j + 1, f"beta_{j + 1}") for j in pair] for pair in pairs]
        layout.append([od.Entry(0x2001, 0, "encoder status")])
        if len(layout) > len(node.tpdo.map):
            raise ArmError(
                f"CanArm: {sdo.name(node.id)} has {len(node.tpdo.map)} TPDOs, "
                f"{len(layout)} are needed for {n_joints} joint angles and the status"
            )
        self._map(node, node.tpdo, "TPDO", layout, [1] * len(layout))
        return pairs

    def _check_identity(self, node: canopen.RemoteNode, section: str) -> None:
        """0x1000 and 0x1018:01/02 as the config (else the EDS) says; a drive's 0x1000 must
        name the CiA 402 profile."""
        cfg = getattr(self.hw, section)
        dictionary = node.object_dictionary
        info = dictionary.device_information
        entries = (od.DEVICE_TYPE, od.VENDOR_ID, od.PRODUCT_CODE, od.REVISION, od.SERIAL)
        found = tuple(self.sdo.get(node, e) for e in entries)
        self.identities[node.id] = found
        expected = {
            od.DEVICE_TYPE: ("device_type", dictionary[0x1000].default),
            od.VENDOR_ID: ("vendor_id", info.vendor_number),
            od.PRODUCT_CODE: ("product_code", info.product_number),
        }
        problems = []
        for (entry, (key, from_eds)), value in zip(expected.items(), found[:3], strict=True):
            want, where = getattr(cfg, key), f"{section}.{key}"
            if want is None:
                want, where = from_eds, f"the EDS {self.sdo.eds(node.id).name}"
            if want is not None and value != want:
                problems.append(f"{entry} is 0x{value:08X}, {where} says 0x{want:08X}")
        if section == "drives" and found[0] & 0xFFFF != od.DEVICE_PROFILE_402:
            problems.append(f"{od.DEVICE_TYPE} 0x{found[0]:08X} is not a CiA 402 drive")
        if problems:
            raise ArmError(
                f"CanArm: {self.sdo.name(node.id)} is not the device {self.hw.source} expects: "
                + "; ".join(problems)
            )
        logger.info(
            "%s: device type 0x%08X, vendor 0x%08X, product 0x%08X, revision 0x%08X, "
            "serial 0x%08X", self.sdo.name(node.id), *found
        )  # fmt: skip

    def _wait_state(self, node: canopen.RemoteNode, done: Callable[[str], bool]) -> str:
        """Read the statusword until ``done(state)`` or ``CONNECT_TIMEOUT``; the last state."""
        deadline = self._clock() + CONNECT_TIMEOUT
        while True:
            status = self.sdo.get(node, od.STATUSWORD)
            self.cycle.statusword[node.id] = status
            state = od.state_of(status)
            if done(state) or self._clock() > deadline:
                return state
            self._sleep(STATE_POLL)

    def _reset_fault(self, node: canopen.RemoteNode, reason: str) -> None:
        """A drive found in FAULT (error code ``reason``), ``reset_faults`` given: a reported
        fault reset that must take the drive out of FAULT."""
        sdo = self.sdo
        logger.warning("%s is in FAULT (error code %s); resetting it", sdo.name(node.id), reason)
        sdo.set(node, od.CONTROLWORD, od.CW_DISABLE_VOLTAGE)
        sdo.set(node, od.CONTROLWORD, od.CW_FAULT_RESET)  # the rising edge of bit 7
        if self._wait_state(node, lambda s: s != od.FAULT) == od.FAULT:
            raise ArmError(
                f"CanArm: {sdo.name(node.id)} stays in FAULT after a fault reset: error "
                f"code {sdo.fault_reason(node)}"
            )
        self.faults_reset.append((node.id, reason))

    def _watch_node(self, node: canopen.RemoteNode) -> None:
        """Switch the node's heartbeat on (0x1017); the watchdog watches it from now on."""
        ms = round(self.hw.heartbeat.node_producer_time * 1000)
        self.sdo.set_checked(node, od.HEARTBEAT_PRODUCER, ms)
        self.watchdog.watch(node.id)

    def _map(
        self,
        node: canopen.RemoteNode,
        pdos: PdoBase,
        kind: str,
        layout: list[list[od.Entry]],
        trans_types: list[int],
    ) -> None:
        """Map PDO n+1 to the entries ``layout[n]`` with ``trans_types[n]`` on its
        predefined COB-ID; switch the node's other PDOs off. Each COB-ID is read first and
        its bit 30 (no RTR) kept as the node has it."""
        for n, pdo in pdos.map.items():
            com = pdo.com_record.od.index
            where = f"{kind}{n} (0x{com:04X} / 0x{pdo.map_array.od.index:04X})"
            cob_id = self.sdo.get(node, od.Entry(com, 1, f"COB-ID of {kind}{n}"))
            pdo.clear()
            pdo.rtr_allowed = not cob_id & od.RTR_NOT_ALLOWED
            pdo.enabled = n <= len(layout)
            pdo.cob_id = pdo.predefined_cob_id if pdo.enabled else cob_id & 0x1FFFFFFF
            pdo.trans_type = trans_types[n - 1] if pdo.enabled else None
            for entry in layout[n - 1] if pdo.enabled else []:
                pdo.add_variable(entry.index, entry.subindex)
            if not pdo.enabled and cob_id & od.PDO_NOT_VALID:
                continue  # unused and already off
            try:
                pdo.save()
            except (SdoCommunicationError, SdoAbortedError) as e:
                raise self.sdo.error(node.id, f"the configuration of {where}", e) from e

    def enable_drives(self, drives: list[canopen.RemoteNode]) -> None:
        """Every drive to OPERATION ENABLED, in lockstep: statusword read and controlword
        written by SDO (a drive in QUICK STOP ACTIVE goes straight back, unless its
        quick-stop input holds it there), the drives not there yet read again every
        ``STATE_POLL`` and all of them once more at the end; then the mode display must show
        profile velocity. Each drive sent a controlword joins :attr:`commanded`."""
        sdo, cycle = self.sdo, self.cycle
        deadline = self._clock() + CONNECT_TIMEOUT
        asked: dict[int, str] = {}  # node id -> the state its last controlword was for
        late = drives
        while True:
            states = {}
            for node in late:
                cycle.statusword[node.id] = sdo.get(node, od.STATUSWORD)
                states[node.id] = od.state_of(cycle.statusword[node.id])
            late = [node for node in late if states[node.id] != od.OPERATION_ENABLED]
            if not late and len(states) == len(drives):
                break
            if not late:  # all there: read every drive once more (none fell back meanwhile)
                late = drives
                continue
            if cycle.fault is not None:
                raise ArmError(f"CanArm: connect failed: {cycle.fault}")
            for node in late:
                state = states[node.id]
                if state in (od.FAULT, od.FAULT_REACTION_ACTIVE):
                    raise ArmError(
                        f"CanArm: {sdo.name(node.id)} went to FAULT while being enabled: "
                        f"error code {sdo.fault_reason(node)}"
                    )
                if asked.get(node.id) != state and state in State402.SW_MASK:
                    self.commanded.add(node.id)
                    sdo.set(node, od.CONTROLWORD, _step_toward(state))
                    asked[node.id] = state
            if self._clock() > deadline:
                raise ArmError(
                    f"CanArm: drives did not reach {od.OPERATION_ENABLED} within "
                    f"{CONNECT_TIMEOUT} s: "
                    + "; ".join(
                        f"{sdo.name(n.id)} is in {states[n.id]} (statusword "
                        f"0x{cycle.statusword[n.id]:04X}{_hint(states[n.id])})"
                        for n in late
                    )
                )
            self._sleep(STATE_POLL)
        cycle.enabled = True
        for node in drives:
            mode = sdo.get(node, od.MODES_OF_OPERATION_DISPLAY)
            if mode != od.PROFILE_VELOCITY_MODE:
                raise ArmError(
                    f"CanArm: {sdo.name(node.id)} shows mode {mode} in "
                    f"{od.MODES_OF_OPERATION_DISPLAY}, not profile velocity "
                    f"({od.PROFILE_VELOCITY_MODE})"
                )
        if cycle.fault is not None:  # a drive stopped, or an EMCY, after the last check
            raise ArmError(f"CanArm: connect failed: {cycle.fault}")

    # -- disconnect ---------------------------------------------------------------------
    def stop_drives(
        self, network: canopen.Network, drives: list[canopen.RemoteNode], problems: list[str]
    ) -> list[tuple[int, str]]:
        """The disconnect of the safe-stop policy, for every drive the session may have
        enabled (all once the connect enabled them; before that, as when the connect failed,
        those in :attr:`commanded`): target 0, the ramp down, quick stop (the drives hold);
        then NMT pre-operational and the heartbeat consumers this session set off. A drive
        that does not answer is skipped and its error added to ``problems``; the others are
        still stopped. Returns (node id, state read back) of each drive quick-stopped."""
        cycle = self.cycle
        dead: set[int] = set()
        stopping = [
            (motor, node)
            for motor, node in enumerate(drives)
            if cycle.enabled or node.id in self.commanded
        ]
        if cycle.enabled:
            cycle.stop()  # before the enable, 0x60FF still holds the 0 of the configuration
        self._wait_standstill(stopping, problems, dead)  # down on 0x6084
        cycle.enabled = False  # the quick stops to come are the PC's own, not a fault
        held = []
        for _, node in stopping:
            if node.id not in dead:
                try:
                    self.sdo.set(node, od.CONTROLWORD, od.CW_QUICK_STOP)  # and hold
                    held.append((node.id, od.state_of(self.sdo.get(node, od.STATUSWORD))))
                except ArmError as e:
                    problems.append(str(e))
                    dead.add(node.id)
        network.nmt.state = "PRE-OPERATIONAL"
        for node in drives:  # a polite goodbye: no heartbeat fault in the drives
            if node.id in self._consuming and node.id not in dead:
                try:
                    self.sdo.set(node, od.HEARTBEAT_CONSUMER_1, 0)
                except ArmError as e:
                    problems.append(str(e))
        return held

    def _wait_standstill(
        self,
        drives: list[tuple[int, canopen.RemoteNode]],
        problems: list[str],
        dead: set[int],
    ) -> None:
        """Read the velocity actual (0x606C) of each (motor, drive) in ``drives`` by SDO
        until all stand still (below ``STANDSTILL``), at most the deceleration ramp from the
        last sample plus ``CONNECT_TIMEOUT``. A drive that does not answer joins ``dead``."""
        units = self.cycle.velocity_units
        ramp = np.abs(self.cycle.motor_velocities) / np.asarray(self.hw.drives.deceleration)
        deadline = self._clock() + float(np.max(ramp)) + CONNECT_TIMEOUT
        moving = list(drives)
        while moving:
            still = []
            for motor, node in moving:
                try:
                    v = self.sdo.get(node, od.VELOCITY_ACTUAL) / units[motor]
                except ArmError as e:
                    problems.append(str(e))
                    dead.add(node.id)
                    continue
                if abs(v) >= STANDSTILL:
                    still.append((motor, node))
            moving = still
            if moving and self._clock() > deadline:
                problems.append(
                    "still moving when the quick stop was sent: "
                    + ", ".join(self.sdo.name(node.id) for _, node in moving)
                )
                return
            if moving:
                self._sleep(self.cycle.dt)


def _hint(state: str) -> str:
    """What a drive that stays in ``state`` while being enabled may mean, for a message."""
    if state == od.QUICK_STOP_ACTIVE:
        return "; its quick-stop input (an emergency stop) may be open"
    return ""


def _step_toward(state: str) -> int:
    """The controlword of the next CiA 402 transition from ``state`` toward OPERATION
    ENABLED."""
    target = od.OPERATION_ENABLED
    nxt = target if (state, target) in State402.TRANSITIONTABLE else None
    nxt = nxt or State402.next_state_indirect(state)
    return State402.TRANSITIONTABLE[(state, nxt)]
