"""The real FCRA over CANopen (python-can + canopen) behind the :class:`~fcra_sim.arm.Arm`
interface, with its safety layer.

The bus (paper Sec. IV-A, V): 3n CiA 402 motor drives in profile velocity mode and one
joint-encoder board, all CANopen nodes; this PC is the NMT master and the SYNC producer.
What :meth:`CanArm.connect` does, in order:

1. NMT pre-operational to all; the watchdog thread starts (it sends the PC's heartbeat).
   Per node by SDO: heartbeat producer time (0x1017); the drives' heartbeat consumer of the
   PC (0x1016:01, so a drive stops when the PC goes silent); the PDO mapping (drive RPDO1:
   controlword 0x6040, mode 0x6060, target velocity 0x60FF, asynchronous; drive TPDO1 on
   SYNC: position actual 0x6064, velocity actual 0x606C; drive TPDO2 on change: statusword
   0x6041, mode display 0x6061; board TPDO1..: the joint angles 0x2000 two per PDO, then
   the encoder status 0x2001, all on SYNC); unused PDOs off.
2. NMT operational; one SYNC gives the first sample (and the motor-angle zeros when
   ``drives.zero_at_connect``).
3. Every drive to OPERATION ENABLED in profile velocity mode, all in lockstep through
   canopen's :class:`~canopen.BaseNode402` (statusword, controlword, the CiA 402 table).

Each :meth:`CanArm.send_action` sends the target velocities at once (RPDOs), waits for the
next SYNC slot of the 50 Hz grid, sends SYNC and waits until every synchronous TPDO of that
SYNC has arrived: the returned state is the arm one period after the previous sample, as a
``SimArm`` step. Observation times are SYNC slots (k * period) since connect.

Safety: commands are clipped to ``drives.max_velocity`` (the Arm base); a watchdog thread
sends the PC's heartbeat (a hung process goes silent, and the drives stop themselves) and
stops the motors when the loop misses ``safety.max_missed_deadlines`` SYNC slots in a row,
when a node's heartbeat is lost or changes NMT state, and on any EMCY; a SYNC not answered in
``bus.sync_timeout``, a drive leaving OPERATION ENABLED, a joint-encoder status bit, a
joint or motor angle beyond its limit stop it too. "Stop" means target velocity 0 to every
drive at once; the fault is latched in :attr:`CanArm.fault` and every later ``send_action``
raises :class:`~fcra_sim.arm.ArmError` with it. :meth:`get_observation` keeps returning the
last complete sample, so a recorder loses nothing. A ``dry_run`` arm does all of this but
always sends zero.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import canopen
import numpy as np
from canopen.emcy import EmcyError
from canopen.nmt import NMT_STATES
from canopen.pdo import PdoMap
from canopen.profiles.p402 import BaseNode402, OperationMode, State402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from fcra_sim.arm import Arm, ArmError, Observation
from fcra_sim.hardware.bus import open_bus
from fcra_sim.hardware.hw_config import HwConfig, as_hw_config

logger = logging.getLogger(__name__)

PROFILE_VELOCITY = "PROFILED VELOCITY"
OPERATION_ENABLED = "OPERATION ENABLED"
CONNECT_TIMEOUT = 1.0
"""Seconds at connect for the first sample and for every drive to reach OPERATION ENABLED."""
NMT_STATE_OPERATIONAL = 5
NOTIFIER_CYCLE = 0.05
"""Seconds the bus receive thread blocks per read; closing a network waits up to this."""


class CanArm(Arm):
    """The FCRA on a CAN bus; see the module docstring for the protocol and the safety rules.

    Args:
        hw_config: a :class:`~fcra_sim.hardware.HwConfig` or the path of its TOML file (the
            shipped twin config when None).
        dry_run: read the sensors and run every check, but always command zero.

    Attributes:
        hw: the hardware config.
        dry_run: as given.
        fault: why the arm was stopped, or None.
        fault_time: when it was stopped, ``time.time()`` (the clock of python-can's frame
            timestamps), or None.
        motor_velocities: [3n] velocity actual (0x606C) of the latest sample, rad/s.
        late_calls: ``send_action`` calls that came after their SYNC slot.
    """

    def __init__(self, hw_config: HwConfig | str | Path | None = None, dry_run: bool = False):
        self.hw = as_hw_config(hw_config)
        super().__init__(
            self.hw.bus.period, self.hw.n_motors, self.hw.n_joints, self.hw.drives.max_velocity
        )
        self.dry_run = dry_run
        drives, joints = self.hw.drives, self.hw.joint_encoders
        self._motor_counts = drives.counts_per_rad()
        self._motor_velocity = drives.velocity_units_per_rad_s()
        self._motor_zero = np.asarray(drives.offset, dtype=float)
        self._motor_limit = np.asarray(drives.max_angle)
        self._joint_counts = joints.counts_per_rad()
        self._joint_zero = np.asarray(joints.offset, dtype=float)
        self.fault: str | None = None
        self.motor_velocities = np.zeros(self.n_motors)
        self.late_calls = 0
        self._reset_session()

    def _reset_session(self) -> None:
        self.network: canopen.Network | None = None
        self.drives: list[BaseNode402] = []
        self.board: canopen.RemoteNode | None = None
        self.fault = None
        self.fault_time: float | None = None
        self._tx_lock = threading.Lock()
        self._sample = threading.Condition()
        self._pending: set[tuple[int, int]] = set()
        self._expected: set[tuple[int, int]] = set()
        self._raw_position = np.zeros(self.n_motors)
        self._raw_velocity = np.zeros(self.n_motors)
        self._raw_joints = np.zeros(self.n_joints)
        self._raw_status = np.zeros(1)
        self._syncs = 0
        self._latest: Observation | None = None
        self._last_sync = 0.0
        self._missed = 0
        self._armed = False
        self._answering = False
        self._heartbeat_seen: dict[int, float] = {}
        self._operational: set[int] = set()
        self._closing = False
        self._stop_watchdog = threading.Event()
        self._watchdog: threading.Thread | None = None

    # -- names for messages -------------------------------------------------------------
    def _name(self, node_id: int) -> str:
        if node_id == self.hw.joint_encoders.node_id:
            return f"joint-encoder board (node {node_id})"
        return f"drive node {node_id} (motor {self.hw.drives.node_ids.index(node_id)})"

    # -- Arm hooks ----------------------------------------------------------------------
    def _connect(self) -> None:
        self._reset_session()
        bus = self.hw.bus
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE  # a quick disconnect
        self.drives = [BaseNode402(i, str(self.hw.drives.eds)) for i in self.hw.drives.node_ids]
        joints = self.hw.joint_encoders
        self.board = canopen.RemoteNode(joints.node_id, str(joints.eds))
        for node in (*self.drives, self.board):
            self.network.add_node(node)
        try:
            self.network.bus = open_bus(bus)
            self.network.connect()
        except Exception as e:
            raise ArmError(
                f"CanArm: cannot open CAN interface {bus.interface!r} channel {bus.channel!r} "
                f"({self.hw.source}): {e}"
            ) from e
        try:
            self._start_session()
        except BaseException:
            self._close_session()
            raise

    def _start_session(self) -> None:
        network = self.network
        network.nmt.state = "PRE-OPERATIONAL"
        now = time.monotonic()
        for node in (*self.drives, self.board):
            self._heartbeat_seen[node.id] = now
            node.nmt.add_heartbeat_callback(self._heartbeat_callback(node.id))
            node.emcy.add_callback(self._emcy_callback(node.id))
        self._stop_watchdog.clear()  # from here on the PC's heartbeat is on the bus
        self._watchdog = threading.Thread(target=self._watch, name="CanArm watchdog", daemon=True)
        self._watchdog.start()
        for node in self.drives:
            self._sdo(node, self._configure_drive)
        self._sdo(self.board, self._configure_board)
        network.nmt.state = "OPERATIONAL"
        self._last_sync = time.monotonic()
        self._sync_and_wait(CONNECT_TIMEOUT)  # nodes just started may take longer
        if self.hw.drives.zero_at_connect:
            self._motor_zero = self._raw_position.copy()
            self._latest = self._observation(self._syncs - 1)
        self._enable_drives()

    def _disconnect(self) -> None:
        self._close_session()

    def _close_session(self) -> None:
        """Drives to SWITCHED ON (no motion), NMT pre-operational, heartbeat consumers off,
        watchdog (and the PC's heartbeat) off, bus closed."""
        self._closing = True
        network = self.network
        try:
            if network is not None and network.bus is not None:
                with self._tx_lock:
                    for node in self.drives:
                        if 0x60FF in node.rpdo_pointers:
                            node.rpdo_pointers[0x60FF].raw = 0
                            node.controlword = State402.CW_SWITCH_ON  # disable operation
                network.nmt.state = "PRE-OPERATIONAL"
                for node in self.drives:  # a polite goodbye: no heartbeat fault in the drives
                    node.sdo[0x1016][1].raw = 0
        except (SdoCommunicationError, SdoAbortedError) as e:
            logger.warning("CanArm: could not switch off a drive's heartbeat consumer: %s", e)
        finally:
            self._stop_watchdog.set()
            if self._watchdog is not None:
                self._watchdog.join()
            if network is not None:
                network.disconnect()
            self.network = None

    def _read(self) -> Observation:
        with self._sample:
            return self._latest

    def _write(self, u: np.ndarray) -> None:
        self._transmit_targets(np.zeros(self.n_motors) if self.dry_run else u)
        self._wait_for_slot()
        self._sync_and_wait()
        self._check_sample()

    def _write_stop(self) -> None:
        with self._tx_lock:
            self._armed = False
            self._send_targets(np.zeros(self.n_motors))

    def send_action(self, u: np.ndarray) -> np.ndarray:
        """Command motor velocities for one control period (see :meth:`Arm.send_action`).

        Raises:
            ArmError: the arm is stopped by a fault (the message says which), now or before.
            ValueError: wrong shape or a non-finite value; the motors are stopped first.
        """
        sent = super().send_action(u)
        if self.dry_run:
            sent = np.zeros(self.n_motors)
            self._last_command = sent
        return sent

    # -- configuration (SDO, pre-operational) -------------------------------------------
    def _sdo(self, node: canopen.RemoteNode, configure: Callable[[canopen.RemoteNode], None]):
        try:
            configure(node)
        except (SdoCommunicationError, SdoAbortedError) as e:
            raise ArmError(
                f"CanArm: {self._name(node.id)} does not accept its configuration by SDO: {e}; "
                f"check power, wiring, node id and bitrate ({self.hw.source})"
            ) from e

    def _configure_drive(self, node: BaseNode402) -> None:
        hb = self.hw.heartbeat
        node.sdo[0x1017].raw = round(hb.node_producer_time * 1000)
        node.sdo[0x1016][1].raw = (hb.pc_node_id << 16) | round(hb.drive_consumer_time * 1000)
        _map(node.rpdo, [[(0x6040, 0), (0x6060, 0), (0x60FF, 0)]], [255])
        _map(node.tpdo, [[(0x6064, 0), (0x606C, 0)], [(0x6041, 0), (0x6061, 0)]], [1, 255])
        node.setup_402_state_machine(read_pdos=False)
        node.rpdo_pointers[0x60FF].raw = 0
        node.rpdo_pointers[0x6060].raw = OperationMode.NAME2CODE[PROFILE_VELOCITY]
        motor = self.hw.drives.node_ids.index(node.id)
        self._expect(node.tpdo[1], [(self._raw_position, motor), (self._raw_velocity, motor)])
        if not node.is_op_mode_supported(PROFILE_VELOCITY):
            raise ArmError(f"CanArm: {self._name(node.id)} does not support {PROFILE_VELOCITY}")

    def _configure_board(self, node: canopen.RemoteNode) -> None:
        cfg = self.hw.joint_encoders
        node.sdo[0x1017].raw = round(self.hw.heartbeat.node_producer_time * 1000)
        board_counts = node.sdo[0x2002].raw
        if board_counts != cfg.counts_per_rev:
            raise ArmError(
                f"CanArm: {self._name(node.id)} reports {board_counts} counts per revolution "
                f"(0x2002), {self.hw.source} says joint_encoders.counts_per_rev = "
                f"{cfg.counts_per_rev}"
            )
        available = node.sdo[0x2000][0].raw
        if available < self.n_joints:
            raise ArmError(
                f"CanArm: {self._name(node.id)} has {available} joint angles, the arm needs "
                f"{self.n_joints}"
            )
        pairs = [list(range(k, min(k + 2, self.n_joints))) for k in range(0, self.n_joints, 2)]
        layout = [[(0x2000, j + 1) for j in pair] for pair in pairs] + [[(0x2001, 0)]]
        if len(layout) > len(node.tpdo.map):
            raise ArmError(
                f"CanArm: {self._name(node.id)} has {len(node.tpdo.map)} TPDOs, "
                f"{len(layout)} are needed for {self.n_joints} joint angles and the status"
            )
        _map(node.tpdo, layout, [1] * len(layout))
        for n, pair in enumerate(pairs, start=1):
            self._expect(node.tpdo[n], [(self._raw_joints, j) for j in pair])
        self._expect(node.tpdo[len(layout)], [(self._raw_status, 0)])

    def _expect(self, pdo: PdoMap, targets: list[tuple[np.ndarray, int]]) -> None:
        """Every SYNC must bring ``pdo``; its values go to ``targets`` (array, index) in order."""
        key = (pdo.pdo_node.node.id, pdo.com_record.od.index)
        self._expected.add(key)

        def on_tpdo(message: PdoMap) -> None:
            with self._sample:
                for var, (array, i) in zip(message.map, targets, strict=True):
                    array[i] = var.raw
                self._pending.discard(key)
                if not self._pending:
                    self._sample.notify_all()

        pdo.add_callback(on_tpdo)

    def _enable_drives(self) -> None:
        """Every drive to OPERATION ENABLED (profile velocity), in lockstep, by BaseNode402."""
        deadline = time.monotonic() + CONNECT_TIMEOUT
        commanded: dict[int, str] = {}
        while True:
            states = {node.id: node.state for node in self.drives}
            modes = {node.id: node.tpdo_values.get(0x6061) for node in self.drives}
            code = OperationMode.NAME2CODE[PROFILE_VELOCITY]
            if all(s == OPERATION_ENABLED for s in states.values()) and all(
                m == code for m in modes.values()
            ):
                return
            if self.fault is not None:
                raise ArmError(f"CanArm: connect failed: {self.fault}")
            if time.monotonic() > deadline:
                late = [
                    f"{self._name(i)} is in {states[i]} (statusword 0x{node.statusword:04X}, "
                    f"mode {modes[i]})"
                    for i, node in zip(states, self.drives, strict=True)
                    if states[i] != OPERATION_ENABLED or modes[i] != code
                ]
                raise ArmError(
                    f"CanArm: drives did not reach {OPERATION_ENABLED} in {PROFILE_VELOCITY} "
                    f"within {CONNECT_TIMEOUT} s: " + "; ".join(late)
                )
            for node in self.drives:
                state = states[node.id]
                if state != OPERATION_ENABLED and commanded.get(node.id) != state:
                    if state == "FAULT":
                        logger.warning("%s is in FAULT; resetting it", self._name(node.id))
                    node.controlword = _step_toward(state, OPERATION_ENABLED)
                    commanded[node.id] = state
            time.sleep(0.001)

    # -- the cycle ----------------------------------------------------------------------
    def _transmit_targets(self, u: np.ndarray) -> None:
        """Send ``u`` now. From rest (the last command was zero) the SYNC grid restarts, so
        a loop may pause while the motors stand still; while they move it may not."""
        with self._tx_lock:
            if self.fault is not None:
                raise ArmError(f"CanArm stopped: {self.fault}")
            now = time.monotonic()
            if not self._armed and now > self._last_sync + self.dt:
                self._last_sync = now
            self._send_targets(u)
            self._armed = bool(np.any(u))

    def _send_targets(self, u: np.ndarray) -> None:
        """Target velocities (rad/s) to every drive now (caller holds the TX lock)."""
        counts = np.round(u * self._motor_velocity).astype(np.int64)
        for node, value in zip(self.drives, counts, strict=True):
            node.rpdo_pointers[0x60FF].raw = int(value)
            node.rpdo_pointers[0x60FF].pdo_parent.transmit()

    def _wait_for_slot(self) -> None:
        """Sleep to the next SYNC slot; count a missed slot, stop after too many in a row."""
        period = self.dt
        with self._tx_lock:  # the schedule changes as one piece for the watchdog
            slot = self._last_sync + period
            late = time.monotonic() - slot
            if late <= 0:
                self._missed = 0
                self._last_sync = slot
            else:
                self.late_calls += 1
                self._missed += 1 + int(late // period)
                self._last_sync = time.monotonic()
            missed = self._missed
        if late <= 0:
            time.sleep(-late)
            return
        limit = self.hw.safety.max_missed_deadlines
        if missed >= limit:
            self._trip(
                f"control loop missed its deadline {missed} times in a row "
                f"(limit {limit}): the last command came {late * 1000:.1f} ms after its SYNC "
                f"slot (period {period * 1000:.0f} ms)"
            )
            raise ArmError(f"CanArm stopped: {self.fault}")

    def _sync_and_wait(self, timeout: float | None = None) -> None:
        """Send SYNC, wait for every synchronous TPDO of it (``bus.sync_timeout`` when
        None), store the sample."""
        timeout = timeout or self.hw.bus.sync_timeout
        with self._sample:
            self._pending = set(self._expected)
            self._answering = True  # the SYNC timeout, not the watchdog, watches this wait
            with self._tx_lock:
                if self.fault is not None:  # stopped meanwhile: no more periods
                    self._answering = False
                    raise ArmError(f"CanArm stopped: {self.fault}")
                self.network.sync.transmit()
            complete = self._sample.wait_for(lambda: not self._pending, timeout)
            self._answering = False
            missing = sorted(self._pending)
            if complete:
                self._syncs += 1
                self._latest = self._observation(self._syncs - 1)
        if not complete:
            names = ", ".join(
                f"{self._name(node)} TPDO{index - 0x1800 + 1}" for node, index in missing
            )
            self._trip(f"SYNC {self._syncs} not answered within {timeout * 1000:.0f} ms by {names}")
            raise ArmError(f"CanArm stopped: {self.fault}")

    def _observation(self, k: int) -> Observation:
        self.motor_velocities = self._raw_velocity / self._motor_velocity
        return Observation(
            time=k * self.dt,
            motor_angles=(self._raw_position - self._motor_zero) / self._motor_counts,
            joint_angles=(self._raw_joints - self._joint_zero) / self._joint_counts,
        )

    def _check_sample(self) -> None:
        """Stop on an encoder-board status bit, a drive not enabled, an angle out of range;
        raise if the arm was stopped meanwhile (by the watchdog or an EMCY)."""
        if self.fault is not None:
            raise ArmError(f"CanArm stopped: {self.fault}")
        problems = []
        status = int(self._raw_status[0])
        if status:
            bad = [f"beta_{k + 1}" for k in range(self.n_joints) if status >> k & 1]
            problems.append(
                f"{self._name(self.hw.joint_encoders.node_id)} reports status 0x{status:04X}"
                + (f" (encoder fault: {', '.join(bad)})" if bad else "")
            )
        for node in self.drives:
            if node.state != OPERATION_ENABLED:
                problems.append(
                    f"{self._name(node.id)} left {OPERATION_ENABLED}: it is in {node.state} "
                    f"(statusword 0x{node.statusword:04X})"
                )
        obs = self._latest
        limit = self.hw.joint_encoders.max_angle
        for k in np.flatnonzero(np.abs(obs.joint_angles) > limit):
            problems.append(f"joint angle beta_{k + 1} = {obs.joint_angles[k]:.3f} rad is "
                            f"beyond its limit {limit} rad")  # fmt: skip
        for i in np.flatnonzero(np.abs(obs.motor_angles) > self._motor_limit):
            problems.append(f"motor angle theta_{i + 1} = {obs.motor_angles[i]:.2f} rad is "
                            f"beyond its limit {self._motor_limit[i]} rad")  # fmt: skip
        if problems:
            self._trip("; ".join(problems))
            raise ArmError(f"CanArm stopped: {self.fault}")

    # -- safety -------------------------------------------------------------------------
    def _trip(self, reason: str) -> None:
        """Latch the first fault and command zero to every drive now (any thread)."""
        with self._tx_lock:
            first = self.fault is None
            if first:
                self.fault = reason
                self.fault_time = time.time()
            self._armed = False
            if self.network is not None and self.network.bus is not None:
                self._send_targets(np.zeros(self.n_motors))
        if first:
            logger.error("CanArm stopped the motors: %s", reason)

    def _emcy_callback(self, node_id: int) -> Callable[[EmcyError], None]:
        def on_emcy(error: EmcyError) -> None:
            if error.code & 0xFF00:  # 0x00xx: error reset
                self._trip(
                    f"EMCY from {self._name(node_id)}: code 0x{error.code:04X} "
                    f"({error.get_desc() or 'unknown'}), error register 0x{error.register:02X}"
                )

        return on_emcy

    def _heartbeat_callback(self, node_id: int) -> Callable[[int], None]:
        def on_heartbeat(state: int) -> None:
            self._heartbeat_seen[node_id] = time.monotonic()
            if state == NMT_STATE_OPERATIONAL:
                self._operational.add(node_id)
            elif node_id in self._operational and not self._closing:
                self._trip(
                    f"{self._name(node_id)} left OPERATIONAL: its heartbeat says "
                    f"{NMT_STATES.get(state, state)}"
                )

        return on_heartbeat

    def _watch(self) -> None:
        """The watchdog thread: sends the PC's heartbeat (so it stops when this thread or
        the whole process does), and stops the arm for a silent control loop or node."""
        period = self.dt
        hb = self.hw.heartbeat
        beat = time.monotonic()
        while not self._stop_watchdog.wait(period / 4):
            try:
                now = time.monotonic()
                if now >= beat:
                    self.network.send_message(0x700 + hb.pc_node_id, [NMT_STATE_OPERATIONAL])
                    beat = max(beat + hb.pc_producer_time, now)
                self._check_loop()
                self._check_heartbeats(now)
            except Exception:  # keep watching; a bus that fails here fails everywhere
                logger.exception("CanArm watchdog")

    def _check_loop(self) -> None:
        period = self.dt
        limit = self.hw.safety.max_missed_deadlines
        with self._tx_lock:
            quiet = time.monotonic() - self._last_sync
            missed = self._missed + max(0, int(quiet // period))
            moving = self._armed and not self._answering
        if moving and self.fault is None and missed >= limit:
            self._trip(
                f"control loop missed its deadline {missed} times in a row (limit "
                f"{limit}): no command for {quiet * 1000:.0f} ms since the last SYNC "
                f"(period {period * 1000:.0f} ms)"
            )

    def _check_heartbeats(self, now: float) -> None:
        silent = self.hw.heartbeat.pc_consumer_time
        for node_id, seen in self._heartbeat_seen.items():
            if self.fault is None and now - seen > silent:
                self._trip(
                    f"heartbeat of {self._name(node_id)} lost: none for "
                    f"{(now - seen) * 1000:.0f} ms (limit {silent * 1000:.0f} ms)"
                )


def _map(pdos, layout: list[list[tuple[int, int]]], trans_types: list[int]) -> None:
    """Map PDO n+1 to the (index, subindex) entries ``layout[n]`` with ``trans_types[n]``;
    disable the node's other PDOs. Written by SDO."""
    for n, pdo in pdos.map.items():
        pdo.clear()
        pdo.cob_id = pdo.predefined_cob_id
        pdo.enabled = n <= len(layout)
        if pdo.enabled:
            for index, subindex in layout[n - 1]:
                pdo.add_variable(index, subindex)
            pdo.trans_type = trans_types[n - 1]
        pdo.save()


def _step_toward(state: str, target: str) -> int:
    """The controlword of the next CiA 402 transition from ``state`` toward ``target``."""
    nxt = target if (state, target) in State402.TRANSITIONTABLE else None
    nxt = nxt or State402.next_state_indirect(state)
    return State402.TRANSITIONTABLE[(state, nxt)]
