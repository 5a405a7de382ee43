"""The SYNC/PDO cycle of :class:`~fcra_sim.hardware.can_arm.CanArm`, and its latched stop.

Each period: the target velocities go out at once (one RPDO per drive), the PC waits for the
next SYNC slot of the grid, sends SYNC and waits until every synchronous TPDO of that SYNC
has arrived (``bus.sync_timeout``); the sample is the arm one period after the previous one.
Observation times are SYNC slots, k * period since connect. A drive's statusword (its TPDO2,
sent on change) that shows any state but OPERATION ENABLED while the drives are enabled
stops the arm the moment it arrives. A sample is checked before it is used: an
encoder-board status bit, a drive not in OPERATION ENABLED, an angle beyond its limit stop
the arm. A stop (from here, or from the watchdog or an EMCY, in any thread) is
:meth:`SyncCycle.trip`: the first reason is latched in :attr:`SyncCycle.fault` and target
velocity 0 goes to every drive at once.

The RPDOs carry the target velocity only, never the controlword: a controlword sent every
period would take a drive that stopped on its own (its quick-stop input, QUICK STOP ACTIVE
with 0x605A = 6) straight back to OPERATION ENABLED (CiA 402 transition 16) before the PC
heard of the stop. The PC writes the controlword by SDO when it means a state change (the
enable at connect, the quick stop at disconnect, :mod:`~fcra_sim.hardware.node_setup`), so
nothing it sends while running can undo a stop the drive made.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import canopen
import numpy as np
from canopen.pdo import PdoMap

from fcra_sim.arm import ArmError, Observation
from fcra_sim.hardware import od
from fcra_sim.hardware.hw_config import HwConfig
from fcra_sim.hardware.sdo import SdoAccess
from fcra_sim.hardware.timebase import Timebase

logger = logging.getLogger(__name__)


class SyncCycle:
    """The 50 Hz exchange with the nodes of ``hw`` on the clock of ``timebase``.

    Per arm: the unit conversions and the motor zeros (taken again at connect when
    ``drives.zero_at_connect``). Per session (:meth:`begin`): the network, the mapped PDOs,
    the latest sample, the schedule and the fault.

    Attributes:
        velocity_units: [3n] 0x60FF units per rad/s of each drive.
        motor_velocities: [3n] velocity actual (0x606C) of the latest sample, rad/s.
        late_calls: steps that came after their SYNC slot.
        fault: why the arm was stopped, or None.
        fault_time: when, ``time.time()`` (the clock of python-can's frame timestamps).
        enabled: the drives are in OPERATION ENABLED (set by the connect, cleared by the
            disconnect before its quick stop); only then do targets go out, and a drive's
            statusword showing another state stops the arm.
        statusword: node id -> the drive's latest statusword (TPDO2, or read by SDO).
        tx_lock: held while targets or SYNC go out and while the schedule changes.
    """

    def __init__(self, hw: HwConfig, sdo: SdoAccess, timebase: Timebase):
        self.hw = hw
        self.sdo = sdo
        self.dt = float(hw.bus.period)
        self.n_motors, self.n_joints = hw.n_motors, hw.n_joints
        self._clock = timebase.now
        self._sleep = timebase.sleep
        drives, joints = hw.drives, hw.joint_encoders
        self.velocity_units = drives.velocity_units_per_rad_s()
        self._motor_counts = drives.counts_per_rad()
        self._motor_zero = np.asarray(drives.offset, dtype=float)
        self._motor_limit = np.asarray(drives.max_angle)
        self._joint_counts = joints.counts_per_rad()
        self._joint_zero = np.asarray(joints.offset, dtype=float)
        self.motor_velocities = np.zeros(self.n_motors)
        self.late_calls = 0
        self.begin(None)

    def begin(self, network: canopen.Network | None) -> None:
        """A new session on ``network``: nothing mapped, no sample, no fault."""
        self.network = network
        self.drives: list[canopen.RemoteNode] = []
        self.fault: str | None = None
        self.fault_time: float | None = None
        self.tx_lock = threading.Lock()
        self._sample = threading.Condition()
        self._pending: set[tuple[int, int]] = set()
        self._expected: set[tuple[int, int]] = set()
        self._raw_position = np.zeros(self.n_motors)
        self._raw_velocity = np.zeros(self.n_motors)
        self._raw_joints = np.zeros(self.n_joints)
        self._raw_status = np.zeros(1)
        self.statusword: dict[int, int] = {}
        self._targets: list[PdoMap] = []
        self._syncs = 0
        self._latest: Observation | None = None
        self._last_sync = 0.0
        self._missed = 0
        self._armed = False
        self.enabled = False
        self._answering = False

    def counts(self, u: np.ndarray) -> np.ndarray:
        """[3n] 0x60FF values of the velocities ``u`` (rad/s)."""
        return np.round(u * self.velocity_units).astype(np.int64)

    # -- the PDOs of a session ----------------------------------------------------------
    def add_drive(self, node: canopen.RemoteNode, motor: int) -> None:
        """Drive ``node`` (of ``motor``), its PDOs mapped: RPDO1 carries its target velocity
        (no controlword), TPDO1 its position and velocity actual every SYNC, TPDO2 its
        statusword."""
        rpdo = node.rpdo[1]
        rpdo.map[0].raw = 0
        self._expect(node.tpdo[1], [(self._raw_position, motor), (self._raw_velocity, motor)])
        node.tpdo[2].add_callback(self._statusword_callback(node.id))
        self.drives.append(node)
        self._targets.append(rpdo)

    def add_board(self, node: canopen.RemoteNode, pairs: list[list[int]]) -> None:
        """The joint-encoder board, its TPDOs mapped: TPDO n the joint angles ``pairs[n - 1]``,
        the next one the encoder status, all every SYNC."""
        for n, pair in enumerate(pairs, start=1):
            self._expect(node.tpdo[n], [(self._raw_joints, j) for j in pair])
        self._expect(node.tpdo[len(pairs) + 1], [(self._raw_status, 0)])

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

    def _statusword_callback(self, node_id: int) -> Callable[[PdoMap], None]:
        """Store the drive's statusword; while enabled, any other state than OPERATION
        ENABLED stops the arm at once (the bus receive thread: no SDO here)."""

        def on_status(message: PdoMap) -> None:
            status = message.map[0].raw
            self.statusword[node_id] = status
            if self.enabled and self.fault is None:
                if od.state_of(status) != od.OPERATION_ENABLED:
                    self.trip(self.left_enabled(node_id, status))

        return on_status

    def left_enabled(self, node_id: int, status: int, why: str = "") -> str:
        """The fault of drive ``node_id`` showing ``status`` instead of OPERATION ENABLED
        (``why``: more, e.g. its error code)."""
        return (
            f"{self.sdo.name(node_id)} left {od.OPERATION_ENABLED}: it is in "
            f"{od.state_of(status)} (statusword 0x{status:04X}{why})"
        )

    # -- the cycle ----------------------------------------------------------------------
    def first_sample(self, timeout: float, zero_motors: bool) -> None:
        """The SYNC grid starts now; one SYNC, answered within ``timeout`` s, gives the first
        sample (and, with ``zero_motors``, the motor angles' zeros)."""
        self._last_sync = self._clock()
        self.sync_and_wait(timeout)
        if zero_motors:
            self._motor_zero = self._raw_position.copy()
            self._latest = self._observation(self._syncs - 1)

    def latest(self) -> Observation | None:
        """The latest complete sample."""
        with self._sample:
            return self._latest

    def step(self, u: np.ndarray) -> None:
        """One period: targets ``u`` (rad/s) out, the next SYNC slot, its sample, checked."""
        self._transmit_targets(u)
        self._wait_for_slot()
        self.sync_and_wait()
        self._check_sample()

    def stop(self) -> None:
        """Target velocity 0 to every enabled drive now; the loop is no longer armed."""
        with self.tx_lock:
            self._armed = False
            self._send_targets(np.zeros(self.n_motors))

    def _transmit_targets(self, u: np.ndarray) -> None:
        """Send ``u`` now. From rest (the last command was zero) the SYNC grid restarts, so
        a loop may pause while the motors stand still; while they move it may not."""
        with self.tx_lock:
            if self.fault is not None:
                raise self.stopped()
            now = self._clock()
            if not self._armed and now > self._last_sync + self.dt:
                self._last_sync = now
            self._send_targets(u)
            self._armed = bool(np.any(u))

    def _send_targets(self, u: np.ndarray) -> None:
        """Target velocities (rad/s) to every enabled drive now (caller holds the TX
        lock); nothing in a dry run."""
        if not self.enabled:
            return
        for pdo, value in zip(self._targets, self.counts(u), strict=True):
            pdo.map[0].raw = int(value)
            pdo.transmit()

    def _wait_for_slot(self) -> None:
        """Sleep to the next SYNC slot; count a missed slot, stop after too many in a row."""
        period = self.dt
        with self.tx_lock:  # the schedule changes as one piece for the watchdog
            slot = self._last_sync + period
            late = self._clock() - slot
            if late <= 0:
                self._missed = 0
                self._last_sync = slot
            else:
                self.late_calls += 1
                self._missed += 1 + int(late // period)
                self._last_sync = self._clock()
            missed = self._missed
        if late <= 0:
            self._sleep(-late)
            return
        limit = self.hw.safety.max_missed_deadlines
        if missed >= limit:
            self.trip(
                f"control loop missed its deadline {missed} times in a row "
                f"(limit {limit}): the last command came {late * 1000:.1f} ms after its SYNC "
                f"slot (period {period * 1000:.0f} ms)"
            )
            raise self.stopped()

    def sync_and_wait(self, timeout: float | None = None) -> None:
        """Send SYNC, wait for every synchronous TPDO of it (``bus.sync_timeout`` when
        None), store the sample."""
        timeout = timeout or self.hw.bus.sync_timeout
        with self._sample:
            self._pending = set(self._expected)
            self._answering = True  # the SYNC timeout, not the watchdog, watches this wait
            with self.tx_lock:
                if self.fault is not None:  # stopped meanwhile: no more periods
                    self._answering = False
                    raise self.stopped()
                self.network.sync.transmit()
            complete = self._sample.wait_for(lambda: not self._pending, timeout)
            self._answering = False
            missing = sorted(self._pending)
            if complete:
                self._syncs += 1
                self._latest = self._observation(self._syncs - 1)
        if not complete:
            names = ", ".join(
                f"{self.sdo.name(node)} TPDO{index - 0x1800 + 1}" for node, index in missing
            )
            self.trip(f"SYNC {self._syncs} not answered within {timeout * 1000:.0f} ms by {names}")
            raise self.stopped()

    def _observation(self, k: int) -> Observation:
        self.motor_velocities = self._raw_velocity / self.velocity_units
        return Observation(
            time=k * self.dt,
            motor_angles=(self._raw_position - self._motor_zero) / self._motor_counts,
            joint_angles=(self._raw_joints - self._joint_zero) / self._joint_counts,
        )

    def _check_sample(self) -> None:
        """Stop on an encoder-board status bit, a drive not enabled, an angle out of range;
        raise if the arm was stopped meanwhile (by the watchdog or an EMCY)."""
        if self.fault is not None:
            raise self.stopped()
        problems = []
        status = int(self._raw_status[0])
        if status:
            bad = [f"beta_{k + 1}" for k in range(self.n_joints) if status >> k & 1]
            problems.append(
                f"{self.sdo.name(self.hw.joint_encoders.node_id)} reports status 0x{status:04X}"
                + (f" (encoder fault: {', '.join(bad)})" if bad else "")
            )
        for node in self.drives if self.enabled else []:
            status = self.statusword[node.id]
            state = od.state_of(status)
            if state != od.OPERATION_ENABLED:
                why = f", error code {self.sdo.fault_reason(node)}" if state == od.FAULT else ""
                problems.append(self.left_enabled(node.id, status, why))
        obs = self._latest
        limit = self.hw.joint_encoders.max_angle
        for k in np.flatnonzero(np.abs(obs.joint_angles) > limit):
            problems.append(f"joint angle beta_{k + 1} = {obs.joint_angles[k]:.3f} rad is "
                            f"beyond its limit {limit} rad")  # fmt: skip
        for i in np.flatnonzero(np.abs(obs.motor_angles) > self._motor_limit):
            problems.append(f"motor angle theta_{i + 1} = {obs.motor_angles[i]:.2f} rad is "
                            f"beyond its limit {self._motor_limit[i]} rad")  # fmt: skip
        if problems:
            self.trip("; ".join(problems))
            raise self.stopped()

    # -- the stop -----------------------------------------------------------------------
    def stopped(self) -> ArmError:
        """The error of every period after a stop: the latched fault, then each enabled
        drive whose latest statusword shows another state, as it is now (a drive whose
        EMCY stopped the arm, say, in FAULT), unless the fault already says so."""
        now = [
            self.left_enabled(node_id, status)
            for node_id, status in list(self.statusword.items())
            if self.enabled and od.state_of(status) != od.OPERATION_ENABLED
        ]
        # [:-1]: the fault may say more inside the parenthesis (the error code)
        new = [s for s in now if s[:-1] not in self.fault]
        return ArmError("; ".join([f"CanArm stopped: {self.fault}", *new]))

    def trip(self, reason: str) -> None:
        """Latch the first fault and command zero to every drive now (any thread)."""
        with self.tx_lock:
            first = self.fault is None
            if first:
                self.fault = reason
                self.fault_time = time.time()
            self._armed = False
            if self.network is not None and self.network.bus is not None:
                self._send_targets(np.zeros(self.n_motors))
        if first:
            logger.error("CanArm stopped the motors: %s", reason)

    def overdue(self, now: float) -> tuple[float, int] | None:
        """For the watchdog at time ``now``: (s since the last SYNC, SYNC slots missed in a
        row) while the motors move and no SYNC is being answered, else None."""
        with self.tx_lock:
            quiet = now - self._last_sync
            missed = self._missed + max(0, int(quiet // self.dt))
            moving = self._armed and not self._answering
        return (quiet, missed) if moving else None
