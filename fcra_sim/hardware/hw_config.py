"""The hardware configuration of the real arm (and of its twin on the bus): one TOML file.

A person edits this file when wiring the arm, so every field is checked on load and a bad
value is an error naming the file, the field and the value. Units: seconds, radians, rad/s;
encoder values in counts. See ``docs/hardware.md`` for each field and
``fcra_sim/hardware/twin_virtual.toml`` for a complete example.

Scaling (motor ``i``, units of docs/architecture.md):
    motor angle [rad] = direction * (0x6064 - offset) * 2 pi / (counts_per_rev * gear_ratio)
    0x60FF target velocity = round(direction * u [rad/s] * gear_ratio
                                   * velocity_units_per_rev_s / (2 pi))
    joint angle [rad] = direction * (counts - offset) * 2 pi / counts_per_rev
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim import storage

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_CONFIG = PACKAGE_DIR / "twin_virtual.toml"
"""The shipped config: the twin on python-can's in-process ``virtual`` interface."""


class HwConfigError(ValueError):
    """A hardware config file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class BusConfig:
    """The CAN bus and the control period.

    Attributes:
        interface: python-can interface name (``socketcan``, ``pcan``, ``virtual``...).
        channel: python-can channel (``can0``, ``PCAN_USBBUS1``, a virtual channel name...).
        bitrate: bit/s.
        period: SYNC period = control period, s (0.02 s: 50 Hz).
        sync_timeout: every TPDO answering a SYNC must arrive within this, s.
        sdo_timeout: every SDO response (connect, disconnect) must arrive within this, s
            (canopen's 0.3 s by default; longer where master and nodes share a loaded,
            not real-time machine, as the twin on the bus does).
        options: more python-can keyword arguments of the interface (e.g. ``port`` of
            udp_multicast).
    """

    interface: str = "virtual"
    channel: str = "fcra"
    bitrate: int = 1_000_000
    period: float = 0.02
    sync_timeout: float = 0.015
    sdo_timeout: float = 0.3
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class HeartbeatConfig:
    """Heartbeats both ways (CiA 301 0x1016 / 0x1017).

    Attributes:
        pc_node_id: node id of the PC's heartbeat (COB-ID 0x700 + id); no device may use it.
        pc_producer_time: the PC sends its heartbeat this often, s.
        drive_consumer_time: a drive stops when it hears no PC heartbeat for this long, s
            (written to each drive's 0x1016:01 at connect).
        node_producer_time: every node sends its heartbeat this often, s (0x1017).
        pc_consumer_time: the PC stops the arm when a node is silent this long, s.
    """

    pc_node_id: int = 127
    pc_producer_time: float = 0.05
    drive_consumer_time: float = 0.25
    node_producer_time: float = 0.05
    pc_consumer_time: float = 0.25


@dataclass(frozen=True)
class SafetyConfig:
    """Attributes:
    max_missed_deadlines: the watchdog stops the motors when the control loop misses this
        many SYNC deadlines in a row.
    abort_connection_option: what a drive does alone when it loses the PC (its heartbeat
        consumer times out), CiA 402 0x6007: 0 nothing, 1 fault, 2 disable voltage,
        3 quick stop (negative: manufacturer specific). Written at connect.
    quick_stop_option: how a drive quick-stops, CiA 402 0x605A: 2 on the quick-stop ramp
        then disabled, 6 on the quick-stop ramp and stay in QUICK STOP ACTIVE, holding
        (see docs/hardware.md for the others). Written at connect.
    communication_error: the drive's NMT state after a communication error, CiA 301
        0x1029:01: 0 pre-operational (no PDO acts until the PC starts it again), 1 no
        change, 2 stopped. Written at connect.
    """

    max_missed_deadlines: int = 2
    abort_connection_option: int = 3
    quick_stop_option: int = 6
    communication_error: int = 0


@dataclass(frozen=True)
class NodeIdentity:
    """The identity a node must report: ``device_type`` (0x1000), ``vendor_id`` (0x1018:01),
    ``product_code`` (0x1018:02); None: the EDS's (its 0x1000 default and [DeviceInfo])."""

    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None


@dataclass(frozen=True)
class DrivesConfig(NodeIdentity):
    """The 3n CiA 402 motor drives, in motor order theta_1..theta_3n.

    Per-motor fields are tuples of length 3n (a scalar in the file applies to every motor).

    Attributes:
        eds: object dictionary of the drives (EDS file).
        node_ids: CANopen node id of the drive of each motor.
        counts_per_rev: encoder counts per revolution of the encoder shaft (0x6064 units).
        gear_ratio: encoder-shaft revolutions per revolution of the motor angle the
            controllers see (1 when the motor drives the leadscrew directly).
        direction: +1 or -1: sign from drive counts to the motor angle of docs/architecture.md.
        offset: 0x6064 counts at motor angle zero (used when zero_at_connect is false).
        velocity_units_per_rev_s: 0x60FF / 0x606C units per encoder-shaft rev/s
            (counts_per_rev for counts/s, 60 for rpm).
        max_velocity: command limit, rad/s (motor angle).
        max_angle: |motor angle| beyond this stops the arm, rad.
        zero_at_connect: motor angles read zero at connect (incremental encoders; the arm
            must be on its home pose), else ``offset`` is the zero.
        acceleration: profile acceleration (0x6083), rad/s^2 of motor angle.
        deceleration: profile deceleration (0x6084), rad/s^2: the ramp of a zero command.
        quick_stop_deceleration: quick-stop deceleration (0x6085), rad/s^2: the ramp of a
            quick stop (PC lost, disconnect). The drive's acceleration unit is taken as its
            velocity unit per second (the CiA 402 default).
        device_type, vendor_id, product_code: the identity every drive must report
            (:class:`NodeIdentity`).
    """

    eds: Path = PACKAGE_DIR / "fcra_drive.eds"
    node_ids: tuple[int, ...] = tuple(range(1, 10))
    counts_per_rev: tuple[int, ...] = (4096,) * 9
    gear_ratio: tuple[float, ...] = (1.0,) * 9
    direction: tuple[int, ...] = (1,) * 9
    offset: tuple[int, ...] = (0,) * 9
    velocity_units_per_rev_s: tuple[float, ...] = (4096.0,) * 9
    max_velocity: tuple[float, ...] = (200.0,) * 9
    max_angle: tuple[float, ...] = (94.0,) * 9
    zero_at_connect: bool = True
    acceleration: tuple[float, ...] = (10000.0,) * 9
    deceleration: tuple[float, ...] = (10000.0,) * 9
    quick_stop_deceleration: tuple[float, ...] = (2000.0,) * 9

    @property
    def count(self) -> int:
        return len(self.node_ids)

    def counts_per_rad(self) -> np.ndarray:
        """[3n] 0x6064 counts per rad of motor angle, signed by direction."""
        return (
            _array(self.direction)
            * _array(self.counts_per_rev)
            * _array(self.gear_ratio)
            / (2 * np.pi)
        )

    def ramp_units(self, key: str) -> list[int]:
        """[3n] ``acceleration``, ``deceleration`` or ``quick_stop_deceleration`` in drive
        units (velocity units per second), as written to 0x6083 / 0x6084 / 0x6085."""
        ramp = np.abs(self.velocity_units_per_rad_s()) * _array(getattr(self, key))
        return [int(v) for v in np.round(ramp)]

    def velocity_units_per_rad_s(self) -> np.ndarray:
        """[3n] 0x60FF units per rad/s of motor velocity, signed by direction."""
        return (
            _array(self.direction)
            * _array(self.velocity_units_per_rev_s)
            * _array(self.gear_ratio)
            / (2 * np.pi)
        )


@dataclass(frozen=True)
class JointEncodersConfig(NodeIdentity):
    """The joint-encoder board: one CANopen node with 2n absolute encoders.

    Attributes:
        eds: object dictionary of the board (EDS file).
        node_id: its CANopen node id.
        counts_per_rev: counts per revolution of each encoder (must match the board's
            0x2002).
        direction: +1 or -1 per joint angle beta_1..beta_2n.
        offset: counts on the straight home pose, per joint angle.
        max_angle: |joint angle| beyond this stops the arm, rad.
        device_type, vendor_id, product_code: the identity the board must report
            (:class:`NodeIdentity`).
    """

    eds: Path = PACKAGE_DIR / "fcra_joint_encoder_board.eds"
    node_id: int = 10
    counts_per_rev: int = 65536
    direction: tuple[int, ...] = (1,) * 6
    offset: tuple[int, ...] = (0,) * 6
    max_angle: float = 0.87

    @property
    def count(self) -> int:
        return len(self.direction)

    def counts_per_rad(self) -> np.ndarray:
        """[2n] counts per rad of joint angle, signed by direction."""
        return _array(self.direction) * self.counts_per_rev / (2 * np.pi)


@dataclass(frozen=True)
class HwConfig:
    """A whole hardware config (see the module docstring); ``source`` is the file it came from."""

    bus: BusConfig = BusConfig()
    heartbeat: HeartbeatConfig = HeartbeatConfig()
    safety: SafetyConfig = SafetyConfig()
    drives: DrivesConfig = DrivesConfig()
    joint_encoders: JointEncodersConfig = JointEncodersConfig()
    source: Path | None = None

    @property
    def n_motors(self) -> int:
        return self.drives.count

    @property
    def n_joints(self) -> int:
        return self.joint_encoders.count

    def with_bus(self, **changes: Any) -> HwConfig:
        """A copy with bus fields changed (e.g. another ``channel`` for a test)."""
        return replace(self, bus=replace(self.bus, **changes))

    def node_ids(self) -> list[int]:
        """Every device node id: the drives, then the joint-encoder board."""
        return [*self.drives.node_ids, self.joint_encoders.node_id]


def _array(values: tuple[float, ...]) -> np.ndarray:
    return np.asarray(values, dtype=float)


# -- loading ------------------------------------------------------------------------------
_SECTIONS = {
    "bus": BusConfig,
    "heartbeat": HeartbeatConfig,
    "safety": SafetyConfig,
    "drives": DrivesConfig,
    "joint_encoders": JointEncodersConfig,
}
_PER_MOTOR = (
    "counts_per_rev", "gear_ratio", "direction", "offset", "velocity_units_per_rev_s",
    "max_velocity", "max_angle", "acceleration", "deceleration", "quick_stop_deceleration",
)  # fmt: skip
_INTS = {"bitrate", "pc_node_id", "max_missed_deadlines", "node_id", "counts_per_rev", "offset",
         "direction", "abort_connection_option", "quick_stop_option",
         "communication_error"}  # fmt: skip
_IDENTITY = tuple(f.name for f in fields(NodeIdentity))
"""Optional UNSIGNED32 fields (absent: the EDS's value)."""


def load_hw_config(path: str | Path | None = None) -> HwConfig:
    """Read and check a hardware config TOML file (the shipped twin config when None).

    Raises:
        HwConfigError: unreadable TOML, an unknown section or field, a wrong type or a value
            out of range; the message names the file and the field (``drives.direction[3]``).
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    raw = storage.read_document(path, "hardware config", HwConfigError)
    return parse_hw_config(raw, path)


def parse_hw_config(raw: dict[str, Any], path: Path) -> HwConfig:
    """Build and check an :class:`HwConfig` from parsed TOML; ``path`` names it in errors and
    anchors relative EDS paths."""
    err = _Errors(path)
    unknown = sorted(set(raw) - set(_SECTIONS))
    if unknown:
        err.add(f"unknown sections {unknown} (known: {sorted(_SECTIONS)})")
    values: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        section = raw.get(name, {})
        if not isinstance(section, dict):
            err.add(f"[{name}] must be a table, got {section!r}")
            section = {}
        values[name] = _section(cls, name, section, path, err)
    err.raise_if_any()
    cfg = HwConfig(**values, source=path)
    _check(cfg, err)
    err.raise_if_any()
    return cfg


class _Errors:
    def __init__(self, path: Path):
        self.path = path
        self.problems: list[str] = []

    def add(self, problem: str) -> None:
        self.problems.append(problem)

    def raise_if_any(self) -> None:
        if self.problems:
            raise HwConfigError(f"{self.path}: " + "; ".join(self.problems))


def _section(cls: type, name: str, table: dict[str, Any], path: Path, err: _Errors) -> Any:
    known = {f.name: f for f in fields(cls)}
    for key in sorted(set(table) - set(known)):
        err.add(f"{name}.{key}: unknown field (known: {sorted(known)})")
    n_motors = len(table.get("node_ids", DrivesConfig.node_ids)) if name == "drives" else 0
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            continue
        where = f"{name}.{key}"
        default = known[key].default
        if key == "options":
            if not isinstance(value, dict):
                err.add(f"{where}: must be a table of python-can arguments, got {value!r}")
            kwargs[key] = dict(value) if isinstance(value, dict) else {}
        elif key == "eds":
            kwargs[key] = _eds_path(value, path, where, err)
        elif key in _IDENTITY:
            kwargs[key] = _scalar(value, int, True, where, err)
            if not 0 <= kwargs[key] <= 0xFFFFFFFF:
                err.add(f"{where}: must be an UNSIGNED32 (0..0xFFFFFFFF), got {value!r}")
        elif name == "drives" and key in _PER_MOTOR:
            kwargs[key] = _per_item(value, n_motors, key in _INTS, where, err)
        elif isinstance(default, tuple):
            kwargs[key] = _per_item(value, None, True, where, err)
        else:
            kwargs[key] = _scalar(value, type(default), key in _INTS, where, err)
    if name == "drives" and "node_ids" in kwargs:
        # scalars left at their 9-motor defaults must follow the number of drives
        for key in _PER_MOTOR:
            if key not in kwargs:
                kwargs[key] = (getattr(DrivesConfig, key)[0],) * n_motors
    return cls(**kwargs)


def _eds_path(value: Any, config_path: Path, field: str, err: _Errors) -> Path:
    if not isinstance(value, str):
        err.add(f"{field}: must be a file path string, got {value!r}")
        return Path()
    for candidate in (config_path.parent / value, PACKAGE_DIR / value):
        if candidate.is_file():
            return candidate.resolve()
    err.add(f"{field}: EDS file {value!r} not found beside the config or in {PACKAGE_DIR}")
    return Path(value)


def _scalar(value: Any, kind: type, integer: bool, field: str, err: _Errors) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            err.add(f"{field}: must be true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            err.add(f"{field}: must be a string, got {value!r}")
        return str(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        err.add(f"{field}: must be a number, got {value!r}")
        return kind()
    if integer and value != int(value):
        err.add(f"{field}: must be an integer, got {value!r}")
    return int(value) if integer else float(value)


def _per_item(
    value: Any, n: int | None, integer: bool, field: str, err: _Errors
) -> tuple[Any, ...]:
    kind = int if integer else float
    if isinstance(value, list):
        if n is not None and len(value) != n:
            err.add(f"{field}: needs one value per drive ({n}), got {len(value)}")
        return tuple(_scalar(v, kind, integer, f"{field}[{i}]", err) for i, v in enumerate(value))
    if n is None:
        err.add(f"{field}: must be a list, got {value!r}")
        return ()
    return (_scalar(value, kind, integer, field, err),) * n


def _check(cfg: HwConfig, err: _Errors) -> None:
    """Range and consistency checks on a well-typed config."""
    b, h, d, j = cfg.bus, cfg.heartbeat, cfg.drives, cfg.joint_encoders
    for where, value in (
        ("bus.bitrate", b.bitrate), ("bus.period", b.period),
        ("bus.sync_timeout", b.sync_timeout), ("bus.sdo_timeout", b.sdo_timeout),
        ("heartbeat.pc_producer_time", h.pc_producer_time),
        ("heartbeat.drive_consumer_time", h.drive_consumer_time),
        ("heartbeat.node_producer_time", h.node_producer_time),
        ("heartbeat.pc_consumer_time", h.pc_consumer_time),
        ("joint_encoders.counts_per_rev", j.counts_per_rev),
        ("joint_encoders.max_angle", j.max_angle),
        ("safety.max_missed_deadlines", cfg.safety.max_missed_deadlines),
    ):  # fmt: skip
        if not value > 0:
            err.add(f"{where}: must be positive, got {value}")
    for producer, consumer in (
        ("pc_producer_time", "drive_consumer_time"), ("node_producer_time", "pc_consumer_time"),
    ):  # fmt: skip
        if getattr(h, consumer) <= getattr(h, producer):
            err.add(f"heartbeat.{consumer} ({getattr(h, consumer)} s) must be longer than "
                    f"heartbeat.{producer} ({getattr(h, producer)} s)")  # fmt: skip
    for where, ms in (("heartbeat.pc_producer_time", h.pc_producer_time),
                      ("heartbeat.node_producer_time", h.node_producer_time),
                      ("heartbeat.drive_consumer_time", h.drive_consumer_time)):  # fmt: skip
        if round(ms * 1000) > 0xFFFF:
            err.add(f"{where}: at most 65.535 s (a 16-bit count of ms), got {ms}")
    if d.count % 3 or d.count == 0:
        err.add(f"drives.node_ids: needs 3 drives per segment, got {d.count}")
    if j.count != 2 * d.count // 3:
        err.add(f"joint_encoders.direction: needs 2 joint angles per 3 drives "
                f"({2 * d.count // 3}), got {j.count}")  # fmt: skip
    if len(j.offset) != j.count:
        err.add(f"joint_encoders.offset: needs {j.count} values, got {len(j.offset)}")
    ids = [*d.node_ids, j.node_id, h.pc_node_id]
    for i, node in enumerate(ids):
        if not 1 <= node <= 127:
            err.add(f"node id {node} (entry {i} of drives.node_ids, joint_encoders.node_id, "
                    "heartbeat.pc_node_id) must be in 1..127")  # fmt: skip
    dupes = sorted({n for n in ids if ids.count(n) > 1})
    if dupes:
        err.add(f"node ids {dupes} used twice across drives.node_ids, joint_encoders.node_id "
                "and heartbeat.pc_node_id")  # fmt: skip
    for group, values in (("drives", d.direction), ("joint_encoders", j.direction)):
        for i, v in enumerate(values):
            if v not in (1, -1):
                err.add(f"{group}.direction[{i}]: must be +1 or -1, got {v}")
    s = cfg.safety
    for where, value, allowed in (
        ("safety.abort_connection_option", s.abort_connection_option, range(-32768, 4)),
        ("safety.quick_stop_option", s.quick_stop_option, range(-32768, 9)),
        ("safety.communication_error", s.communication_error, range(3)),
    ):  # fmt: skip
        if value not in allowed:
            err.add(f"{where}: must be in {allowed.start}..{allowed.stop - 1}, got {value}")
    for key in ("counts_per_rev", "gear_ratio", "velocity_units_per_rev_s", "max_velocity",
                "max_angle", "acceleration", "deceleration",
                "quick_stop_deceleration"):  # fmt: skip
        for i, v in enumerate(getattr(d, key)):
            if not v > 0:
                err.add(f"drives.{key}[{i}]: must be positive, got {v}")
    if not err.problems:
        top = np.abs(d.velocity_units_per_rad_s()) * np.asarray(d.max_velocity)
        for i in np.flatnonzero(top >= 2**31):
            err.add(f"drives.max_velocity[{i}]: {d.max_velocity[i]} rad/s is {top[i]:.3g} "
                    "0x60FF units, beyond INTEGER32")  # fmt: skip
        for key in ("acceleration", "deceleration", "quick_stop_deceleration"):
            ramp = np.abs(d.velocity_units_per_rad_s()) * np.asarray(getattr(d, key))
            for i in np.flatnonzero((np.round(ramp) < 1) | (ramp >= 2**32)):
                err.add(f"drives.{key}[{i}]: {getattr(d, key)[i]} rad/s^2 is {ramp[i]:.3g} "
                        "drive units/s, outside UNSIGNED32 1..2^32-1")  # fmt: skip


def as_hw_config(config: HwConfig | str | Path | None) -> HwConfig:
    """``config`` itself, or the config loaded from that TOML path (the shipped one if None)."""
    return config if isinstance(config, HwConfig) else load_hw_config(config)
