"""The real FCRA over CANopen (python-can + canopen) behind the :class:`~fcra_sim.arm.Arm`
interface, with its safety layer.

The bus (paper Sec. IV-A, V): 3n CiA 402 motor drives in profile velocity mode and one
joint-encoder board, all CANopen nodes; this PC is the NMT master, the SYNC producer and a
heartbeat producer. The object-dictionary entries are named in :mod:`fcra_sim.hardware.od`.
What :meth:`CanArm.connect` does, in order (everything by confirmed SDO, read before write):

1. NMT pre-operational to all; the watchdog thread starts and with it the PC's heartbeat.
2. Every drive, before anything is written: identity (0x1000, 0x1018) against the config,
   and the statusword (0x6041): every drive found in QUICK STOP ACTIVE or FAULT is reported
   by name (:attr:`CanArm.found_stopped`, a warning: it may be a pressed emergency stop);
   drives in FAULT, each with its error code (0x603F) and error register (0x1001), are an
   error unless ``reset_faults``, and then reset (and reported). Each drive, then the board:
   the heartbeat producer (0x1017), and from that moment the PC watches that node's
   heartbeat; what the drive does alone when the PC dies (0x6007 abort connection option,
   0x1029:01 communication error, 0x1016:01 heartbeat consumer of the PC), how it stops
   (0x605A quick stop option, 0x6083 / 0x6084 / 0x6085 ramps), all read back; the PDO
   mapping, each PDO's COB-ID read first so the drive's bit 30 (no RTR) is kept (drive
   RPDO1: target velocity 0x60FF, on receipt, no controlword; drive TPDO1 on SYNC: position
   actual 0x6064, velocity actual 0x606C; drive TPDO2 on change: statusword, mode display;
   board TPDO1..: the joint angles 0x2000 two per PDO, then the encoder status 0x2001, on
   SYNC; unused PDOs off); profile velocity mode (0x6060 = 3, 0x6502 must support it),
   target velocity 0.
3. NMT operational; one SYNC gives the first sample (and the motor-angle zeros when
   ``drives.zero_at_connect``).
4. Unless ``dry_run``: every drive to OPERATION ENABLED, in lockstep, statusword read and
   controlword written by SDO (a drive found in QUICK STOP ACTIVE goes back: a connect is
   the deliberate restart); then the mode display (0x6061) must show profile velocity.
   A dry run leaves the drives as they are (disabled after power-on) and never sends a
   controlword or a target.

A connect that fails stops what it started: every drive it sent a controlword to gets the
disconnect below (target 0, quick stop, holding), the heartbeat consumers it set go off,
and its error names the drives it left holding.

Each :meth:`CanArm.send_action` sends the target velocities at once (RPDOs), waits for the
next SYNC slot of the 50 Hz grid, sends SYNC and waits until every synchronous TPDO of that
SYNC has arrived: the returned state is the arm one period after the previous sample, as a
``SimArm`` step. It returns the command as the drives receive it (:meth:`CanArm.quantise`:
0x60FF is an integer). Observation times are SYNC slots (k * period) since connect.

The safe-stop policy (docs/hardware.md, "Safety"): a fault the PC sees (a missed deadline,
a lost heartbeat, an EMCY, a SYNC not answered, a drive leaving OPERATION ENABLED, seen in
its statusword TPDO the moment it arrives, an encoder status bit, an angle beyond its
limit) sends target velocity 0 to every drive at once: the drives ramp down on 0x6084 and
hold, enabled; a drive that stopped on its own stays as it is, since the PC never sends a
controlword while running (the RPDOs carry targets only). When the PC goes silent, each drive
stops alone: its heartbeat consumer times out after ``drive_consumer_time``, and 0x6007 /
0x605A (quick stop, ramp 0x6085, stay in QUICK STOP ACTIVE, holding) take it from there.
:meth:`disconnect` sends zero, waits for the ramp, quick-stops every drive (holding torque:
the cables stay tensioned), goes pre-operational and switches the heartbeat consumers off;
a drive that does not answer is reported and the others are still stopped. A fault is
latched in :attr:`CanArm.fault`; every later ``send_action`` raises
:class:`~fcra_sim.arm.ArmError` with it; :meth:`get_observation` keeps returning the last
complete sample, so a recorder loses nothing.

The parts, one job each, composed here: :class:`~fcra_sim.hardware.sdo.SdoAccess` (SDO
with errors that say what failed), :class:`~fcra_sim.hardware.node_setup.NodeSetup` (the
configuration at connect, the enable, the stop at disconnect),
:class:`~fcra_sim.hardware.sync_cycle.SyncCycle` (the SYNC/PDO cycle, the sample checks and
the latched stop), :class:`~fcra_sim.hardware.watchdog.Watchdog` (the PC's heartbeat, the
loop deadline, the nodes' heartbeats and EMCYs).

Timing runs on the injected ``timebase`` (:mod:`fcra_sim.hardware.timebase`: clock, sleep
and the watchdog's periodic task; wall-clock time by default), so the deadline, watchdog
and heartbeat rules can be tested on a simulated clock.
"""

from __future__ import annotations

import logging
from pathlib import Path

import canopen
import numpy as np

from fcra_sim.arm import Arm, ArmError, Observation
from fcra_sim.hardware import od
from fcra_sim.hardware.bus import open_bus
from fcra_sim.hardware.hw_config import HwConfig, as_hw_config
from fcra_sim.hardware.node_setup import CONNECT_TIMEOUT, NodeSetup
from fcra_sim.hardware.sdo import SdoAccess
from fcra_sim.hardware.sync_cycle import SyncCycle
from fcra_sim.hardware.timebase import SYSTEM_TIME, Timebase
from fcra_sim.hardware.watchdog import Watchdog

logger = logging.getLogger(__name__)

NOTIFIER_CYCLE = 0.05
"""Seconds the bus receive thread blocks per read; closing a network waits up to this."""


class CanArm(Arm):
    """The FCRA on a CAN bus; see the module docstring for the protocol and the safety rules.

    Args:
        hw_config: a :class:`~fcra_sim.hardware.HwConfig` or the path of its TOML file (the
            shipped twin config when None).
        dry_run: read the sensors and run every check, but leave the drives disabled and
            send no command (``send_action`` returns zeros).
        reset_faults: reset a drive found in FAULT at connect (after reporting its error
            code); without it such a drive is an error.
        timebase: the clock and sleep of the deadlines, the watchdog and the heartbeat
            times, and the watchdog's periodic task (wall-clock time when None).

    Attributes:
        hw: the hardware config.
        dry_run, reset_faults: as given.
        sdo: SDO access to the nodes.
        cycle: the SYNC/PDO cycle (kept from session to session: the units, the motor
            zeros, ``late_calls``).
        watchdog, setup: the watchdog and the SDO side of the current session (new at each
            connect).
        network, drives, board: the canopen network and nodes of the current session.
        disconnect_problems: what failed at the last disconnect (a drive not answering).
    """

    def __init__(
        self,
        hw_config: HwConfig | str | Path | None = None,
        dry_run: bool = False,
        reset_faults: bool = False,
        timebase: Timebase | None = None,
    ):
        self.hw = as_hw_config(hw_config)
        self._time = timebase or SYSTEM_TIME
        self.sdo = SdoAccess(self.hw)
        self.cycle = SyncCycle(self.hw, self.sdo, self._time)
        scale = np.abs(self.cycle.velocity_units)
        # the limit is a velocity the drives can receive: whole 0x60FF units
        u_max = np.floor(np.asarray(self.hw.drives.max_velocity) * scale) / scale
        super().__init__(self.hw.bus.period, self.hw.n_motors, self.hw.n_joints, u_max)
        self.dry_run = dry_run
        self.reset_faults = reset_faults
        self.disconnect_problems: list[str] = []
        self._new_session(None)

    def _new_session(self, network: canopen.Network | None) -> None:
        self.network = network
        self.drives: list[canopen.RemoteNode] = []
        self.board: canopen.RemoteNode | None = None
        self.cycle.begin(network)
        self.watchdog = Watchdog(self.hw, self.cycle, self._time, self.sdo.name)
        self.setup = NodeSetup(
            self.hw, self.sdo, self.cycle, self.watchdog, self._time, self.reset_faults
        )

    # -- what the parts know ------------------------------------------------------------
    @property
    def fault(self) -> str | None:
        """Why the arm was stopped, or None."""
        return self.cycle.fault

    @property
    def fault_time(self) -> float | None:
        """When it was stopped, ``time.time()`` (the clock of python-can's frame
        timestamps), or None."""
        return self.cycle.fault_time

    @property
    def motor_velocities(self) -> np.ndarray:
        """[3n] velocity actual (0x606C) of the latest sample, rad/s."""
        return self.cycle.motor_velocities

    @property
    def late_calls(self) -> int:
        """``send_action`` calls that came after their SYNC slot."""
        return self.cycle.late_calls

    @property
    def identities(self) -> dict[int, tuple[int, ...]]:
        """Node id -> (device type, vendor-ID, product code, revision, serial) as read at
        connect."""
        return self.setup.identities

    @property
    def found_stopped(self) -> list[tuple[int, str]]:
        """(node id, state with its statusword, and error code in FAULT) of each drive the
        last connect found in QUICK STOP ACTIVE or FAULT."""
        return self.setup.found_stopped

    @property
    def faults_reset(self) -> list[tuple[int, str]]:
        """(node id, error) of each drive reset at connect."""
        return self.setup.faults_reset

    # -- Arm hooks ----------------------------------------------------------------------
    def quantise(self, u: np.ndarray) -> np.ndarray:
        """[3n] ``u`` (rad/s) as the drives receive it: 0x60FF rounded to whole velocity
        units, back in rad/s; zeros in a dry run (nothing is sent)."""
        if self.dry_run:
            return np.zeros(self.n_motors)
        return self.cycle.counts(u) / self.cycle.velocity_units

    def _connect(self) -> None:
        bus = self.hw.bus
        network = canopen.Network()
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE  # a quick disconnect
        self._new_session(network)
        drives, joints = self.hw.drives, self.hw.joint_encoders
        self.drives = [
            canopen.RemoteNode(i, od.object_dictionary(drives.eds, i)) for i in drives.node_ids
        ]
        self.board = canopen.RemoteNode(
            joints.node_id, od.object_dictionary(joints.eds, joints.node_id)
        )
        for node in (*self.drives, self.board):
            node.sdo.RESPONSE_TIMEOUT = bus.sdo_timeout
            network.add_node(node)
        try:
            network.bus = open_bus(bus)
            network.connect()
        except Exception as e:
            raise ArmError(
                f"CanArm: cannot open CAN interface {bus.interface!r} channel {bus.channel!r} "
                f"({self.hw.source}): {e}"
            ) from e
        try:
            self._start_session()
        except BaseException as e:
            held = self._close_session()
            if held:
                names: dict[str, list[str]] = {}
                for node_id, state in held:
                    names.setdefault(state, []).append(self.sdo.name(node_id))
                summary = (
                    "the failed connect sent target 0 and quick stop to every drive it had "
                    "commanded: "
                    + "; ".join(
                        f"in {state}{', holding' if state == od.QUICK_STOP_ACTIVE else ''}: "
                        + ", ".join(nodes)
                        for state, nodes in names.items()
                    )
                    + "; the heartbeat consumers it set are off"
                )
                logger.warning("CanArm: %s", summary)
                if isinstance(e, ArmError):
                    raise ArmError(f"{e}. Stopped: {summary}") from e
            raise

    def _start_session(self) -> None:
        network, cycle, setup = self.network, self.cycle, self.setup
        network.nmt.state = "PRE-OPERATIONAL"
        self.watchdog.start(network, (*self.drives, self.board))
        setup.survey_drives(self.drives)
        for motor, node in enumerate(self.drives):
            setup.configure_drive(node, motor)
            cycle.add_drive(node, motor)
        cycle.add_board(self.board, setup.configure_board(self.board))
        network.nmt.state = "OPERATIONAL"
        # nodes just started may take longer than bus.sync_timeout to answer the first SYNC
        cycle.first_sample(CONNECT_TIMEOUT, self.hw.drives.zero_at_connect)
        if not self.dry_run:
            setup.enable_drives(self.drives)

    def _disconnect(self) -> None:
        self._close_session()

    def _close_session(self) -> list[tuple[int, str]]:
        """The disconnect of the safe-stop policy (:meth:`NodeSetup.stop_drives`), then the
        watchdog (and the PC's heartbeat) off and the bus closed. A drive that does not
        answer is skipped and reported in :attr:`disconnect_problems`; the others are still
        stopped. Returns (node id, state) of each drive quick-stopped."""
        self.watchdog.closing = True
        network = self.network
        problems: list[str] = []
        held: list[tuple[int, str]] = []
        try:
            if network is not None and network.bus is not None:
                held = self.setup.stop_drives(network, self.drives, problems)
        finally:
            self.watchdog.stop()
            if network is not None:
                network.disconnect()
            self.network = self.cycle.network = None
            self.disconnect_problems = problems
        for problem in problems:
            logger.warning("CanArm disconnect: %s", problem)
        return held

    def _read(self) -> Observation:
        return self.cycle.latest()

    def _write(self, u: np.ndarray) -> None:
        self.cycle.step(u)

    def _write_stop(self) -> None:
        self.cycle.stop()
