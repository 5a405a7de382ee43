"""The MuJoCo twin answering on a CAN bus as the real arm's CANopen nodes.

:class:`TwinOnBus` puts one CiA 402 drive per motor
(:class:`~fcra_sim.hardware.cia402_drive.VelocityDrive`) and a CiA 301 joint-encoder board
(:class:`~fcra_sim.hardware.cia301_device.Cia301Device`) on a python-can bus, with the object
dictionaries shipped in this package, so :class:`~fcra_sim.hardware.can_arm.CanArm` or any
CANopen master sees the arm's devices: NMT (both resets), SDO with the standard aborts, PDO
mapping and transmission types in any NMT state, heartbeat producer and consumer, EMCY, the
drive state machine with 0x605A, 0x6007 and halt (docs/hardware.md, "The twin on the bus:
what it implements").

Every SYNC: the synchronous RPDOs take effect; the twin advances one control period with
the demand velocity of every drive (its target velocity in OPERATION ENABLED, else 0;
nothing moves while no drive is enabled); the drives' 0x6064 / 0x606C and the board's 2n
joint-angle counts (0x2000) are latched; then the synchronous TPDOs go out. One
``SimArm.get_observation`` per SYNC, so a seeded twin on the bus sees the same sensor noise
as the same ``SimArm`` driven directly. The twin's motors follow their demand at once (the
ramps 0x6083..0x6085 are stored, not modelled): a stop is complete by the next SYNC.

Injected events: :meth:`TwinOnBus.silence` (a node stops its heartbeat), :meth:`TwinOnBus.mute`
(a node stops answering SYNC), :meth:`TwinOnBus.fault` (an EMCY; a drive also enters FAULT),
:meth:`TwinOnBus.quick_stop_input` (a drive's quick-stop input, as an emergency-stop chain
opens), :meth:`TwinOnBus.undervoltage` (a drive's DC link drops),
:meth:`TwinOnBus.reboot`, :meth:`TwinOnBus.break_encoder`. :attr:`TwinOnBus.command_log`
records every target velocity a drive received, with the time it went on the bus.
"""

from __future__ import annotations

import functools
import threading
import time
from pathlib import Path
from typing import TypedDict, Unpack

import canopen
import numpy as np

from fcra_sim.config import ArmConfig
from fcra_sim.hardware import od
from fcra_sim.hardware.bus import open_bus
from fcra_sim.hardware.can_arm import NOTIFIER_CYCLE, CanArm
from fcra_sim.hardware.cia301_device import SYNC_COB_ID, Cia301Device, DeviceBus
from fcra_sim.hardware.cia402_drive import VelocityDrive
from fcra_sim.hardware.hw_config import HwConfig, as_hw_config
from fcra_sim.twin.sim_arm import SimArm

CONSUMER_POLL = 0.005
"""s between two checks of the heartbeat consumers."""


class TwinOptions(TypedDict, total=False):
    """The keywords of :class:`TwinOnBus` after its hw_config, each optional."""

    payload: float | None
    seed: int | None
    cfg: ArmConfig | None


class TwinOnBus:
    """The twin as the arm's CANopen nodes on the bus of ``hw_config``.

    Args:
        hw_config: a :class:`HwConfig` or a path to its TOML file (the shipped twin config
            when None).
        payload: end-effector payload, kg.
        seed: seed of the twin's sensor noise.
        cfg: the twin's physics; ``ArmConfig()`` when None. Its control period must equal
            the bus period and its motor count the number of drives.

    Use as a context manager (or :meth:`start` / :meth:`close`).

    Attributes:
        sim: the :class:`SimArm` behind the nodes.
        drives: the drives, motor order (``.node``: the canopen ``LocalNode``).
        encoder_board: the joint-encoder board; ``board`` is its ``LocalNode``.
        command_log: (time s, motor index, target velocity rad/s) for every target velocity
            a drive received, in arrival order; the time is the frame's bus timestamp
            (python-can's, ``time.time()`` clock), when the command went on the bus.
        sync_count: SYNCs answered.
        sync_log: bus timestamp of every SYNC, s (``time.time()`` clock).
    """

    def __init__(
        self,
        hw_config: HwConfig | str | Path | None = None,
        payload: float | None = None,
        seed: int | None = None,
        cfg: ArmConfig | None = None,
    ):
        self.hw = as_hw_config(hw_config)
        self.sim = SimArm(cfg, payload=payload, seed=seed)
        sim_cfg = self.sim.cfg
        if abs(sim_cfg.control_dt - self.hw.bus.period) > 1e-12:
            raise ValueError(
                f"TwinOnBus: the twin's control_dt ({sim_cfg.control_dt} s) must equal "
                f"bus.period ({self.hw.bus.period} s) of {self.hw.source}"
            )
        if sim_cfg.n_motors != self.hw.n_motors or sim_cfg.n_joints != self.hw.n_joints:
            raise ValueError(
                f"TwinOnBus: the twin has {sim_cfg.n_motors} motors and {sim_cfg.n_joints} "
                f"joint angles, {self.hw.source} has {self.hw.n_motors} drives and "
                f"{self.hw.n_joints} joint encoders"
            )
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE  # a quick disconnect
        self.command_log: list[tuple[float, int, float]] = []
        self.sync_count = 0
        self.sync_log: list[float] = []
        self._lock = threading.RLock()
        self._stop_monitor = threading.Event()
        self._monitor: threading.Thread | None = None
        drives = self.hw.drives
        self._drive_counts = drives.counts_per_rad()
        self._drive_velocity = drives.velocity_units_per_rad_s()
        self._drive_offset = np.asarray(drives.offset)
        self._joint_counts = self.hw.joint_encoders.counts_per_rad()
        self._joint_offset = np.asarray(self.hw.joint_encoders.offset)
        self._last_motor_angles = np.zeros(self.hw.n_motors)
        bus = DeviceBus(self.network, self._lock)
        self.drives = [
            VelocityDrive(
                bus, node_id, od.object_dictionary(drives.eds, node_id), motor,
                on_target=functools.partial(self._log_target, motor),
            )
            for motor, node_id in enumerate(drives.node_ids)
        ]  # fmt: skip
        self._by_id = {d.id: d for d in self.drives}
        board = self.hw.joint_encoders.node_id
        self.encoder_board = Cia301Device(
            bus, board, od.object_dictionary(self.hw.joint_encoders.eds, board)
        )
        self.board = self.encoder_board.node
        self.devices: list[Cia301Device] = [*self.drives, self.encoder_board]
        self.network.subscribe(SYNC_COB_ID, self._on_sync)

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> TwinOnBus:
        """Connect to the bus, settle the twin at home, power every node on (boot-up,
        PRE-OPERATIONAL, EDS defaults)."""
        self.sim.connect()
        self._last_motor_angles = np.zeros(self.hw.n_motors)
        self.network.bus = open_bus(self.hw.bus)
        self.network.connect()
        for device in self.devices:
            device.muted = False
        for drive in self.drives:
            drive.quick_stop_input = drive.undervoltage = False
            drive.measure(int(self._drive_offset[drive.motor]), 0)  # motor angles 0 at home
        for device in self.devices:
            device.power_on()
        self._stop_monitor.clear()
        self._monitor = threading.Thread(target=self._watch_heartbeats, daemon=True)
        self._monitor.start()
        return self

    def close(self) -> None:
        """Stop every heartbeat and leave the bus. Safe to call twice."""
        self._stop_monitor.set()
        if self._monitor is not None:
            self._monitor.join()
            self._monitor = None
        if self.network.bus is not None:
            for device in self.devices:
                device.node.nmt.stop_heartbeat()
            self.network.disconnect()
        self.sim.disconnect()

    def __enter__(self) -> TwinOnBus:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- twin API -----------------------------------------------------------------------
    def set_payload(self, mass: float) -> None:
        """Change the twin's payload, kg."""
        with self._lock:
            self.sim.set_payload(mass)

    def target_velocities(self) -> np.ndarray:
        """[3n] the velocity each drive demands of its motor now, rad/s: its target velocity
        (0x60FF) in OPERATION ENABLED, profile velocity mode and no halt, else 0."""
        with self._lock:
            return np.array([d.demand for d in self.drives]) / self._drive_velocity

    def drive_states(self) -> list[str]:
        """The CiA 402 state of each drive, motor order."""
        with self._lock:
            return [d.state for d in self.drives]

    # -- injected events ----------------------------------------------------------------
    def silence(self, node_id: int) -> None:
        """Node ``node_id`` stops sending its heartbeat (it still answers otherwise)."""
        with self._lock:
            self._device(node_id).node.nmt.stop_heartbeat()

    def mute(self, node_id: int) -> None:
        """Node ``node_id`` stops answering SYNC: its synchronous TPDOs never arrive."""
        with self._lock:
            self._device(node_id).muted = True

    def break_encoder(self, joint: int) -> None:
        """The board flags the encoder of joint angle ``joint`` (0-based) in its status."""
        with self._lock:
            board = self.encoder_board
            board.store(0x2001, 0, board.get(0x2001) | (1 << joint))

    def reboot(self, node_id: int) -> None:
        """Node ``node_id`` restarts (a brown-out): boot-up message, PRE-OPERATIONAL, EDS
        defaults (so no heartbeat and no PDOs until configured again), motor stopped."""
        self._device(node_id).power_on()

    def fault(self, node_id: int, code: int = 0x2310) -> None:
        """Node ``node_id`` sends an EMCY with ``code`` (default 0x2310: over-current); a
        drive also enters FAULT and stops its motor."""
        with self._lock:
            device = self._device(node_id)
            if isinstance(device, VelocityDrive):
                device.fault(code)
            else:
                device.raise_error("injected", code)

    def quick_stop_input(self, node_id: int, active: bool = True) -> None:
        """Drive ``node_id``'s quick-stop input (an emergency-stop chain): ``active``, the
        drive quick-stops by itself as its 0x605A says and refuses to be enabled; released
        (``active=False``), the master's next controlword counts again (with 0x605A 5-8 an
        enable operation from QUICK STOP ACTIVE resumes motion: transition 16)."""
        self._drive(node_id).set_quick_stop_input(active)

    def undervoltage(self, node_id: int, active: bool = True) -> None:
        """Drive ``node_id``'s DC link drops (``active``): EMCY 0x3220 and the drive
        disables itself (SWITCH ON DISABLED) until the voltage is back (``active=False``)."""
        self._drive(node_id).set_undervoltage(active)

    def _device(self, node_id: int) -> Cia301Device:
        for device in self.devices:
            if device.id == node_id:
                return device
        raise KeyError(f"TwinOnBus: no node {node_id} (nodes {[d.id for d in self.devices]})")

    def _drive(self, node_id: int) -> VelocityDrive:
        if node_id not in self._by_id:
            raise KeyError(f"TwinOnBus: node {node_id} is not a drive (drives {list(self._by_id)})")
        return self._by_id[node_id]

    # -- bus handlers (the network's receive thread) -------------------------------------
    def _log_target(self, motor: int, stamp: float | None, value: int) -> None:
        t = time.time() if stamp is None else stamp
        self.command_log.append((t, motor, value / self._drive_velocity[motor]))

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._lock:
            self.sync_count += 1
            self.sync_log.append(timestamp)
            for device in self.devices:
                device.on_sync_received(timestamp)
            demand = np.array([d.demand for d in self.drives]) / self._drive_velocity
            if any(d.enabled for d in self.drives):
                self.sim.send_action(demand)
            obs = self.sim.get_observation()
            motors = obs.motor_angles
            velocity = (motors - self._last_motor_angles) / self.sim.dt
            self._last_motor_angles = motors
            position = self._drive_offset + np.round(motors * self._drive_counts)
            speed = np.round(velocity * self._drive_velocity)
            for d in self.drives:
                d.measure(int(position[d.motor]), int(speed[d.motor]))
            joints = self._joint_offset + np.round(obs.joint_angles * self._joint_counts)
            for k, counts in enumerate(joints, start=1):
                self.encoder_board.store(0x2000, k, int(counts))
            for device in self.devices:
                device.on_sync_transmit()

    def _watch_heartbeats(self) -> None:
        """The nodes' heartbeat consumers (0x1016), every ``CONSUMER_POLL`` s."""
        while not self._stop_monitor.wait(CONSUMER_POLL):
            now = time.monotonic()
            for device in self.devices:
                device.poll(now)


class TwinCanArm(CanArm):
    """A :class:`CanArm` with its own :class:`TwinOnBus` in the same process: the whole
    CANopen path of the real arm, answered by the twin (``make_arm("can", ...)`` on a
    ``virtual`` bus). Arguments as :class:`CanArm`'s; ``twin``: the keywords of
    :class:`TwinOnBus` (``payload``, ``seed``, ``cfg``).

    Attributes:
        twin: the twin; it starts with :meth:`connect` and stops with :meth:`disconnect`.
    """

    def __init__(
        self,
        hw_config: HwConfig | str | Path | None = None,
        dry_run: bool = False,
        reset_faults: bool = False,
        **twin: Unpack[TwinOptions],
    ):
        super().__init__(hw_config, dry_run=dry_run, reset_faults=reset_faults)
        self.twin = TwinOnBus(self.hw, **twin)

    def _connect(self) -> None:
        self.twin.start()
        try:
            super()._connect()
        except BaseException:
            self.twin.close()
            raise

    def _disconnect(self) -> None:
        try:
            super()._disconnect()
        finally:
            self.twin.close()
