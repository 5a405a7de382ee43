"""Standard-behaving CiA 402 velocity drives on canopen LocalNodes, for testing CanArm.

Written apart from the project's twin on the bus (``fcra_sim.hardware.twin_on_bus``) and
from ``fcra_sim.hardware.od``, from CiA 301 / CiA 402 as a drive vendor implements them:

- NMT: boot-up, then PRE-OPERATIONAL; PDOs only in OPERATIONAL, with the mapping and
  COB-IDs held in the object dictionary at the moment the node enters OPERATIONAL.
- SDO rules of the PDO parameters: a valid PDO's COB-ID may only change its bit 31; its
  mapping only while it is invalid and its count 0; mapped objects must exist and be
  mappable; ``require_no_rtr`` drives abort a TPDO COB-ID without bit 30 (0x06090030).
- Heartbeat producer at 0x1017 (0 after power-on unless ``boot_heartbeat_ms``); heartbeat
  consumer 0x1016:01, monitoring from the first heartbeat after it is written; on its
  time-out: EMCY 0x8130, error register bit 4, 0x6007 (0 none, 1 fault, 2 disable voltage,
  3 quick stop) and 0x1029:01 (0 pre-operational, 1 no change, 2 stopped).
- The CiA 402 state machine on the controlword (fault reset on the rising edge of bit 7),
  statusword bits 0..6 and 9; quick stop as 0x605A says (0 coast, 1/2 ramp then disabled,
  5/6 ramp then hold in QUICK STOP ACTIVE); a fault: EMCY, 0x603F, 0x1001, FAULT, the motor
  ramps down on 0x6085 and the power stage goes off. Transitions follow commands: a
  controlword acts when it is received, a stored one never acts again by itself.
- Drive-side events, as a test injects them: the quick-stop input (the way an external
  emergency-stop chain is wired to drives: while it is open the drive takes every
  controlword as a quick stop, so it cannot be enabled; closed again, it stays where it is
  until a new command), a fault of its own, and a drop out of OPERATION ENABLED by itself
  (SWITCHED ON, SWITCH ON DISABLED).
- Profile velocity mode only (0x6060 = 3): the velocity follows 0x60FF on the ramps 0x6083
  (away from zero) and 0x6084 (toward zero); position integrates it. Torque is on in
  OPERATION ENABLED, QUICK STOP ACTIVE and while a fault reaction ramps down.

Time: every drive runs on a :class:`Timebase` (``fcra_sim.hardware.timebase``): on
:class:`SimulatedTime` the drives, their timers and the PC's watchdog advance together and
deterministically; on wall-clock time a thread polls the drives every millisecond.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import itertools
import threading
import time as wall_time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
from can.interfaces import virtual
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ODRecord, ODVariable, export_od, import_od
from canopen.sdo import SdoAbortedError

from fcra_sim.hardware import HwConfig, load_hw_config

DRIVE_IDS = list(range(21, 30))
BOARD_ID = 30
"""Node ids of the nine drives and the joint-encoder board of :func:`real_arm_config`."""


def real_arm_config(eds: Path, *, max_missed_deadlines: int, **drives) -> HwConfig:
    """docs/hardware.md's real-arm timing (consumers 250 ms; sync_timeout 1 s, loose:
    wall-clock SYNC waits run on a loaded machine) on a fresh virtual channel, for these
    drives (``eds``, node ids DRIVE_IDS, board BOARD_ID) in rpm units
    (velocity_units_per_rev_s = 60); ``drives`` replaces further drive fields."""
    hw = load_hw_config()
    return dataclasses.replace(
        hw,
        bus=dataclasses.replace(hw.bus, channel=f"cia-{uuid.uuid4().hex[:8]}", sync_timeout=1.0),
        heartbeat=dataclasses.replace(
            hw.heartbeat, drive_consumer_time=0.25, pc_consumer_time=0.25
        ),
        safety=dataclasses.replace(hw.safety, max_missed_deadlines=max_missed_deadlines),
        drives=dataclasses.replace(
            hw.drives, eds=eds, node_ids=tuple(DRIVE_IDS), velocity_units_per_rev_s=(60.0,) * 9,
            counts_per_rev=(60,) * 9, **drives,
        ),
        joint_encoders=dataclasses.replace(hw.joint_encoders, node_id=BOARD_ID),
    )  # fmt: skip


ABORT_RANGE = 0x06090030
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_INCOMPATIBLE = 0x06040043
ABORT_STATE = 0x08000022
"""SDO abort codes: value range exceeded, object cannot be mapped, general parameter
incompatibility, data cannot be transferred because of the present device state."""

# statusword of each state: bits 0..6 (bit 4 voltage enabled, bit 5 quick stop off), bit 9 remote
STATUS = {
    "NOT READY TO SWITCH ON": 0x0200,
    "SWITCH ON DISABLED": 0x0250,
    "READY TO SWITCH ON": 0x0231,
    "SWITCHED ON": 0x0233,
    "OPERATION ENABLED": 0x0237,
    "QUICK STOP ACTIVE": 0x0217,
    "FAULT REACTION ACTIVE": 0x021F,
    "FAULT": 0x0218,
}
NMT_STATE_CODES = {"INITIALISING": 0, "STOPPED": 4, "OPERATIONAL": 5, "PRE-OPERATIONAL": 127}


def _deliver_bus(timeout: float = 0.2) -> None:
    """Wait (wall clock, at most ``timeout`` s) until every frame sent on python-can's
    ``virtual`` channels has been taken off its receivers' queues by their notifier threads.

    A simulated clock runs much faster than the wall clock, and the receivers are threads:
    without this, a sleeping test could move time past a heartbeat that a receiver has not
    read yet, and the watchdog would see a node fall silent that never did. A receiver that
    moves the clock itself (a drive taking ``sdo_time`` to answer, in its notifier's thread)
    does not wait: its own queue cannot drain while it sleeps."""
    if threading.current_thread().name.startswith(f"{can.Notifier.__qualname__} for bus"):
        return
    deadline = wall_time.monotonic() + timeout
    while any(not q.empty() for queues in virtual.channels.values() for q in queues):
        if wall_time.monotonic() > deadline:
            return
        wall_time.sleep(1e-4)
    wall_time.sleep(0)  # let the last frame's callback run before time moves on


class SimulatedTime:
    """A clock that moves only when someone sleeps: ``sleep(dt)`` runs every periodic task
    that falls due, in time order, in the sleeping thread (one at a time), and lets the bus
    deliver what each task sent before time moves on (:func:`_deliver_bus`)."""

    def __init__(self, start: float = 100.0):
        self._now = start
        self._lock = threading.RLock()
        self._tasks: list[tuple[float, int, float, Callable[[float], None]]] = []
        self._ids = itertools.count()
        self._cancelled: set[int] = set()

    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        with self._lock:
            end = self._now + max(0.0, seconds)
        while True:
            with self._lock:
                if not (self._tasks and self._tasks[0][0] <= end):
                    self._now = max(self._now, end)
                    return
                due, key, period, step = heapq.heappop(self._tasks)
                if key in self._cancelled:
                    continue
                self._now = max(self._now, due)
                heapq.heappush(self._tasks, (due + period, key, period, step))
                step(self._now)
            _deliver_bus()  # unlocked: a receiver's callback may use the clock

    advance = sleep

    def every(self, period: float, step: Callable[[float], None], name: str):
        with self._lock:
            key = next(self._ids)
            heapq.heappush(self._tasks, (self._now + period, key, period, step))

        def cancel() -> None:
            with self._lock:
                self._cancelled.add(key)

        return cancel


@dataclass
class Behaviour:
    """How one drive differs from the defaults of its EDS.

    Attributes:
        boot_heartbeat_ms: 0x1017 after power-on.
        require_no_rtr: TPDO COB-IDs must have bit 30 set.
        boot_mode: 0x6060 after power-on (3: already in profile velocity, no TPDO change).
        boot_fault: 0x603F of a fault present at power-on (None: none).
        fault_stays: a fault reset does not clear the fault (its cause is still there).
        quick_stop_options: the 0x605A values the drive accepts.
        sdo_time: simulated seconds each SDO access takes (advances the timebase).
        counts_per_unit_s: position counts per (velocity unit x s): 1 for counts/s.
    """

    boot_heartbeat_ms: int = 0
    require_no_rtr: bool = False
    boot_mode: int = 0
    boot_fault: int | None = None
    fault_stays: bool = False
    quick_stop_options: tuple[int, ...] = (0, 1, 2, 5, 6)
    sdo_time: float = 0.0
    counts_per_unit_s: float = 1.0


class _ClockedNmt(NmtSlave):
    """canopen's NMT slave without its wall-clock heartbeat thread: the drive's own timer
    (on its timebase) sends the heartbeat at the period written to 0x1017."""

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        self._heartbeat_time_ms = 0

    def update_heartbeat(self) -> None:
        pass

    @property
    def period(self) -> float:
        return self._heartbeat_time_ms / 1000


@functools.lru_cache(maxsize=256)
def _dictionary(eds: str, node_id: int):
    """The EDS for ``node_id``, parsed once (the drives only read it)."""
    return import_od(eds, node_id)


class _Node(canopen.LocalNode):
    def __init__(self, node_id: int, eds: str | Path):
        super().__init__(node_id, _dictionary(str(eds), node_id))
        self._write_callbacks.remove(self.nmt.on_write)
        self.nmt = _ClockedNmt(self.id, self)
        self.add_write_callback(self.nmt.on_write)


@dataclass
class _Ramp:
    """Velocity moving at ``rate`` (units/s^2) from ``v0`` at ``t0`` toward ``target``;
    position ``p0`` at ``t0``."""

    t0: float = 0.0
    v0: float = 0.0
    p0: float = 0.0
    target: float = 0.0
    rate: float = 1.0

    def velocity(self, t: float) -> float:
        step = self.rate * max(0.0, t - self.t0)
        gap = self.target - self.v0
        return self.target if abs(gap) <= step else self.v0 + step * (1 if gap > 0 else -1)

    def position(self, t: float) -> float:
        dt = max(0.0, t - self.t0)
        ramp = min(dt, abs(self.target - self.v0) / self.rate)
        v1 = self.velocity(self.t0 + ramp)
        return self.p0 + 0.5 * (self.v0 + v1) * ramp + self.target * (dt - ramp)


class Cia402Drive:
    """One drive on ``network`` (see the module docstring)."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        eds: str | Path,
        timebase,
        behaviour: Behaviour | None = None,
    ):
        self.id = node_id
        self.time = timebase
        self.b = behaviour or Behaviour()
        self.network = network
        self.node = _Node(node_id, eds)
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0x80, self._on_sync)
        network.subscribe(0, self._on_nmt)
        self.lock = threading.RLock()
        self.received: list[tuple[float, int]] = []
        """(time, 0x60FF) of every target velocity received (SDO or RPDO)."""
        self.controlwords: list[tuple[float, int]] = []
        """(time, 0x6040) of every controlword received (SDO or RPDO)."""
        self.quick_stop_open = False
        """The quick-stop input is open (the emergency-stop chain is broken)."""
        self.dead = False
        self._rpdo = False
        self.profile = 0x6041 in self.node.object_dictionary
        """A CiA 402 drive; without 0x6041 a plain CiA 301 node (the encoder board)."""
        self._consumes: set[int] = set()
        self.power_on()

    def kill(self) -> None:
        """The drive dies (power loss of its logic): no SDO answer, heartbeat, PDO."""
        with self.lock:
            self.dead = True
            self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)

    # -- power, NMT -----------------------------------------------------------------------
    def power_on(self) -> None:
        with self.lock:
            self.node.data_store.clear()
            self.state = "NOT READY TO SWITCH ON"
            self.controlword = 0
            self.ramp = _Ramp(t0=self.time.now())
            self.error_code = 0
            self.error_register = 0
            self._rx: dict[int, list[tuple[int, int, int]]] = {}
            self._tx: list[tuple[int, int, list[tuple[int, int, int]]]] = []
            self._sent: dict[int, bytes] = {}
            self._syncs = 0
            self._next_beat = 0.0
            self._seen: dict[int, float] = {}
            self._consumer_fired = False
            self._set(0x1017, 0, self.b.boot_heartbeat_ms)
            if self.profile:
                self._set(0x6060, 0, self.b.boot_mode)
            self.node.nmt.send_command(0x81)  # boot-up message
            self.node.nmt.send_command(0x80)  # pre-operational (starts 0x1017's heartbeat)
            self._next_beat = self.time.now() + self.node.nmt.period
            self.state = "SWITCH ON DISABLED"
            if self.b.boot_fault is not None:
                self._fault(self.b.boot_fault)

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            if self.dead:
                return
            if self.node.nmt.state == "OPERATIONAL" and not self._tx and not self._rx:
                self._start_pdos()
            elif self.node.nmt.state != "OPERATIONAL":
                self._stop_pdos()

    # -- object dictionary ----------------------------------------------------------------
    def _od(self, index: int, subindex: int):
        obj = self.node.object_dictionary[index]
        return obj if isinstance(obj, ODVariable) else obj[subindex]

    def _get(self, index: int, subindex: int = 0) -> int:
        """The stored value (as written, else the EDS default)."""
        var = self._od(index, subindex)
        raw = self.node.data_store.get(index, {}).get(subindex)
        if raw is None:
            return var.value if var.value is not None else var.default
        return var.decode_raw(raw)

    def _live(self, index: int, subindex: int) -> int:
        """The value now: measured or state objects, else the stored one."""
        now = self.time.now()
        if subindex == 0 and index == 0x6041:
            return STATUS[self.state]
        if subindex == 0 and index == 0x6061:
            return self._get(0x6060) if self._get(0x6060) == 3 else 0
        if subindex == 0 and index == 0x6064:
            return round(self.ramp.position(now) * self.b.counts_per_unit_s)
        if subindex == 0 and index == 0x606C:
            return round(self.ramp.velocity(now))
        if subindex == 0 and index == 0x603F:
            return self.error_code
        if subindex == 0 and index == 0x1001:
            return self.error_register
        return self._get(index, subindex)

    def _set(self, index: int, subindex: int, value: int) -> None:
        self.node.data_store.setdefault(index, {})[subindex] = self._od(index, subindex).encode_raw(
            value
        )

    def _on_read(self, index: int, subindex: int, od) -> int:
        """An SDO upload (the only reader of the node's get_data here)."""
        self.time.sleep(self.b.sdo_time)
        with self.lock:
            return self._live(index, subindex)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """An SDO download or a mapped RPDO entry (``self._rpdo``: no SDO time)."""
        if not self._rpdo:
            self.time.sleep(self.b.sdo_time)
        with self.lock:
            value = od.decode_raw(data)
            if 0x1400 <= index <= 0x1BFF:
                self._check_pdo_write(index, subindex, value)
            elif index == 0x1016:
                self._check_consumer(value)
            elif index == 0x6060 and value not in (0, 3):
                raise SdoAbortedError(ABORT_RANGE)
            elif index == 0x605A and value not in self.b.quick_stop_options:
                raise SdoAbortedError(ABORT_RANGE)
            elif index == 0x6007 and not -32768 <= value <= 3:
                raise SdoAbortedError(ABORT_RANGE)
            elif index in (0x6083, 0x6084, 0x6085) and value == 0:
                raise SdoAbortedError(ABORT_RANGE)
            elif index == 0x1017:
                self._next_beat = self.time.now() + value / 1000
            elif index == 0x6040:
                self.controlwords.append((self.time.now(), value))
                self._on_controlword(value)
            elif index == 0x60FF:
                self.received.append((self.time.now(), value))
                if self.state == "OPERATION ENABLED":
                    self._move(value, self._ramp_rate(value))

    def _check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        """CiA 301 rules of the PDO communication (0x14xx, 0x18xx) and mapping (0x16xx,
        0x1Axx) parameters."""
        mapping = bool(index & 0x200)
        com = index & ~0x200
        valid = not self._get(com, 1) & (1 << 31)
        if not mapping:
            if subindex != 1:
                return
            if valid and not value & (1 << 31) and value & 0x7FF != self._get(com, 1) & 0x7FF:
                raise SdoAbortedError(ABORT_RANGE)  # a valid PDO's COB-ID cannot change
            if index >= 0x1800 and self.b.require_no_rtr and not value & (1 << 30):
                raise SdoAbortedError(ABORT_RANGE)
            return
        if valid:
            raise SdoAbortedError(ABORT_STATE)
        if subindex > 0:
            if self._get(index, 0) != 0:
                raise SdoAbortedError(ABORT_STATE)
            target, sub = value >> 16, (value >> 8) & 0xFF
            try:
                if not self._od(target, sub).pdo_mappable:
                    raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            except KeyError:
                raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None

    def _check_consumer(self, value: int) -> None:
        producer = (value >> 16) & 0x7F
        current = self._get(0x1016, 1)
        if producer == self.id or (value and current and value != current):
            raise SdoAbortedError(ABORT_INCOMPATIBLE)
        self._seen.pop(producer, None)
        self._consumer_fired = False
        if producer and producer not in self._consumes:
            self._consumes.add(producer)
            self.network.subscribe(0x700 + producer, self._on_heartbeat)

    # -- PDOs -----------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        return [
            (v >> 16, (v >> 8) & 0xFF, v & 0xFF)
            for v in (self._get(map_index, k) for k in range(1, self._get(map_index, 0) + 1))
        ]

    def _start_pdos(self) -> None:
        for n in range(512):
            if 0x1400 + n in self.node.object_dictionary:
                cob = self._get(0x1400 + n, 1)
                if not cob & (1 << 31):
                    self._rx[cob & 0x7FF] = self._mapping(0x1600 + n)
                    self.network.subscribe(cob & 0x7FF, self._on_rpdo)
            if 0x1800 + n in self.node.object_dictionary:
                cob = self._get(0x1800 + n, 1)
                if not cob & (1 << 31):
                    trans = self._get(0x1800 + n, 2)
                    self._tx.append((cob & 0x7FF, trans, self._mapping(0x1A00 + n)))
        self._send_event_pdos(force=True)

    def _stop_pdos(self) -> None:
        for cob in self._rx:
            self.network.unsubscribe(cob, self._on_rpdo)
        self._rx, self._tx, self._sent = {}, [], {}

    def _pack(self, mapping: list[tuple[int, int, int]]) -> bytes:
        return b"".join(self._od(i, s).encode_raw(self._live(i, s)) for i, s, _ in mapping)

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            if self.dead or can_id not in self._rx:
                return
            offset = 0
            self._rpdo = True
            try:
                for index, subindex, bits in self._rx[can_id]:
                    size = bits // 8
                    self.node.set_data(index, subindex, data[offset : offset + size])
                    offset += size
            finally:
                self._rpdo = False

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            if self.dead or self.node.nmt.state != "OPERATIONAL":
                return
            self._syncs += 1
            for cob, trans, mapping in self._tx:
                if 1 <= trans <= 240 and self._syncs % trans == 0:
                    self.network.send_message(cob, self._pack(mapping))

    def _send_event_pdos(self, force: bool = False) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        for cob, trans, mapping in self._tx:
            if trans >= 254:
                data = self._pack(mapping)
                if force or self._sent.get(cob) != data:
                    self._sent[cob] = data
                    self.network.send_message(cob, data)

    # -- CiA 402 --------------------------------------------------------------------------
    @property
    def torque(self) -> bool:
        """The power stage is on (the motor holds or moves)."""
        return self.state in ("OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE")

    def velocity(self) -> float:
        """Velocity actual now, drive units."""
        with self.lock:
            return self.ramp.velocity(self.time.now())

    def _ramp_rate(self, target: float) -> float:
        v = self.ramp.velocity(self.time.now())
        away = abs(target) > abs(v) and target * v >= 0
        return float(self._get(0x6083 if away else 0x6084))

    def _move(self, target: float, rate: float) -> None:
        now = self.time.now()
        self.ramp = _Ramp(now, self.ramp.velocity(now), self.ramp.position(now), target, rate)

    def _coast(self) -> None:
        """Power stage off: the motor is no longer driven (its speed is taken as gone)."""
        self._move(0.0, float("inf"))

    def _enter(self, state: str) -> None:
        if state == self.state:
            return
        was = self.state
        self.state = state
        if state == "QUICK STOP ACTIVE":
            option = self._get(0x605A)
            if option == 0:
                self.state = "SWITCH ON DISABLED"
                self._coast()
            else:
                slow = option in (1, 5)
                self._move(0.0, float(self._get(0x6084 if slow else 0x6085)))
        elif state == "OPERATION ENABLED":
            target = self._get(0x60FF)
            self._move(target, self._ramp_rate(target))
        elif state in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON"):
            if was in ("OPERATION ENABLED", "QUICK STOP ACTIVE"):
                self._coast()
        self._send_event_pdos()

    def _on_controlword(self, cw: int) -> None:
        rising = cw & ~self.controlword
        self.controlword = cw
        if self.quick_stop_open:
            cw &= ~0x04  # the input in series with bit 2: every command is a quick stop
        s = self.state
        if s in ("FAULT", "FAULT REACTION ACTIVE"):
            if rising & 0x80 and s == "FAULT" and not self.b.fault_stays:
                self.error_code = 0
                self.error_register = 0
                self.node.emcy.reset()
                self._enter("SWITCH ON DISABLED")
            return
        if cw & 0x80:
            return
        if cw & 0x02 == 0:  # disable voltage
            self._enter("SWITCH ON DISABLED")
        elif cw & 0x04 == 0:  # quick stop
            if s == "OPERATION ENABLED":
                self._enter("QUICK STOP ACTIVE")
            elif s != "QUICK STOP ACTIVE":
                self._enter("SWITCH ON DISABLED")
        elif cw & 0x0F == 0x06:  # shutdown
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self._enter("READY TO SWITCH ON")
        elif cw & 0x0F == 0x07:  # switch on / disable operation
            if s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                self._enter("SWITCHED ON")
        elif cw & 0x0F == 0x0F:  # enable operation
            if s == "READY TO SWITCH ON":
                self._enter("SWITCHED ON")
                self._enter("OPERATION ENABLED")
            elif s == "SWITCHED ON":
                self._enter("OPERATION ENABLED")
            elif s == "QUICK STOP ACTIVE" and self._get(0x605A) in (5, 6, 7, 8):
                self._enter("OPERATION ENABLED")

    def _fault(self, code: int, register: int = 0x01) -> None:
        self.error_code = code
        self.error_register |= register
        if self.node.nmt.state in ("PRE-OPERATIONAL", "OPERATIONAL"):
            self.node.emcy.send(code, self.error_register)
        moving = self.state in ("OPERATION ENABLED", "QUICK STOP ACTIVE")
        self.state = "FAULT REACTION ACTIVE" if moving else "FAULT"
        if moving:
            self._move(0.0, float(self._get(0x6085)))
        self._send_event_pdos()

    def fault(self, code: int = 0x2310) -> None:
        """A fault of the drive's own (default 0x2310: continuous over-current)."""
        with self.lock:
            self._fault(code, 0x03)

    def quick_stop_input(self, open_: bool) -> None:
        """The quick-stop input opens (``open_``: an emergency stop pressed) or closes again.
        Opening it is a quick stop command (0x605A decides: 5/6 hold in QUICK STOP ACTIVE);
        closing it changes no state."""
        with self.lock:
            self.quick_stop_open = open_
            if open_ and self.state not in ("FAULT", "FAULT REACTION ACTIVE"):
                self._on_controlword(self.controlword)

    def drop_to(self, state: str) -> None:
        """The drive leaves OPERATION ENABLED by itself for ``state``: SWITCHED ON (an
        internal disable operation), SWITCH ON DISABLED (its enable input opens) or READY
        TO SWITCH ON; the power stage goes off."""
        if state not in ("SWITCHED ON", "SWITCH ON DISABLED", "READY TO SWITCH ON"):
            raise ValueError(f"drop_to: {state!r} is not a state a drive drops to by itself")
        with self.lock:
            self._enter(state)

    # -- timers ---------------------------------------------------------------------------
    def _on_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            if not self.dead:
                self._seen[can_id - 0x700] = self.time.now()

    def last_heard(self, node_id: int) -> float:
        """When the heartbeat consumer last heard ``node_id``."""
        with self.lock:
            return self._seen[node_id]

    def poll(self, now: float) -> None:
        """The drive's timers: heartbeat producer, heartbeat consumer, fault reaction."""
        with self.lock:
            if self.dead:
                return
            period = self.node.nmt.period
            if period and now >= self._next_beat:
                state = NMT_STATE_CODES.get(self.node.nmt.state, 127)
                self.network.send_message(0x700 + self.id, [state])
                self._next_beat = max(self._next_beat + period, now)
            consumer = self._get(0x1016, 1) if self.profile else 0
            producer, limit = (consumer >> 16) & 0x7F, (consumer & 0xFFFF) / 1000
            seen = self._seen.get(producer)
            if limit and seen is not None and now - seen > limit and not self._consumer_fired:
                self._consumer_fired = True
                self._lost_master()
            if self.state == "FAULT REACTION ACTIVE" and self.ramp.velocity(now) == 0:
                self.state = "FAULT"
                self._coast()
                self._send_event_pdos()
            if self.state == "QUICK STOP ACTIVE" and self._get(0x605A) in (1, 2):
                if self.ramp.velocity(now) == 0:
                    self._enter("SWITCH ON DISABLED")

    def _lost_master(self) -> None:
        self.error_register |= 0x11
        self.node.emcy.send(0x8130, self.error_register)
        option = self._get(0x6007)
        if option == 1:
            self._fault(0x8130, 0x11)
        elif option == 2:
            self._enter("SWITCH ON DISABLED")
        elif option == 3 and self.state == "OPERATION ENABLED":
            self._enter("QUICK STOP ACTIVE")
        behaviour = self._get(0x1029, 1) if 0x1029 in self.node.object_dictionary else 0
        if behaviour != 1 and self.node.nmt.state == "OPERATIONAL":
            self.node.nmt.state = "PRE-OPERATIONAL" if behaviour == 0 else "STOPPED"
            self._stop_pdos()


@dataclass
class DriveRack:
    """Drives on one canopen network on ``channel`` of python-can's ``virtual`` bus,
    polled on ``timebase``, and a joint-encoder board (``board``: node id and EDS) served
    by the same code as a plain CiA 301 node: its encoder counts stay at their defaults.
    Use as a context manager."""

    channel: str
    node_ids: list[int]
    eds: str | Path
    timebase: object
    board: tuple[int, str | Path]
    behaviours: dict[int, Behaviour] = field(default_factory=dict)

    def __enter__(self) -> DriveRack:
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect(interface="virtual", channel=self.channel)
        self.drives = {
            i: Cia402Drive(self.network, i, self.eds, self.timebase, self.behaviours.get(i))
            for i in self.node_ids
        }
        board_id, board_eds = self.board
        self.encoder_board = Cia402Drive(self.network, board_id, board_eds, self.timebase)
        self._cancel = self.timebase.every(0.001, self.poll, "drive rack")
        return self

    def poll(self, now: float) -> None:
        for drive in (*self.drives.values(), self.encoder_board):
            drive.poll(now)

    def __exit__(self, *exc) -> None:
        self._cancel()
        self.network.disconnect()

    def __getitem__(self, node_id: int) -> Cia402Drive:
        return self.drives[node_id]

    def states(self) -> list[str]:
        return [d.state for d in self.drives.values()]


def vendor_eds(source: Path, dest: Path, vendor_id: int = 0x000000AB) -> Path:
    """A vendor-like drive EDS from ``source``: 4 RPDOs and 4 TPDOs with CiA 402 default
    mappings (RPDO1 controlword; TPDO1 statusword), TPDO COB-IDs with bit 30 set, its own
    vendor-ID, and 0x6007 defaulting to 0 (no action)."""
    od = import_od(str(source))
    for n in range(4):
        for base in (0x1400, 0x1600, 0x1800, 0x1A00):
            if base + n not in od:
                od.add_object(_copy_record(od[base], base + n, n))
        _default(od[0x1400 + n][1], f"$NODEID+0x{0x200 + 0x100 * n:X}")
        _default(od[0x1800 + n][1], f"$NODEID+0x{(1 << 30) | (0x180 + 0x100 * n):X}")
        _default(od[0x1800 + n][2], "255")
        for mapping in (od[0x1600 + n], od[0x1A00 + n]):
            for sub in mapping.subindices:
                _default(mapping[sub], "0")
    _default(od[0x1600][0], "1")
    _default(od[0x1600][1], "0x60400010")
    _default(od[0x1A00][0], "1")
    _default(od[0x1A00][1], "0x60410010")
    _default(od[0x6007], "0")
    _default(od[0x1018][1], f"0x{vendor_id:08X}")
    od.device_information.vendor_number = vendor_id
    od.device_information.vendor_name = "Example Drives Inc."
    export_od(od, str(dest), doc_type="eds")
    return dest


def _default(var: ODVariable, raw: str) -> None:
    var.default_raw = raw
    var.relative = "$NODEID" in raw
    var.default = int(raw.replace("$NODEID+", ""), 0)


def _copy_record(base: ODRecord, index: int, n: int) -> ODRecord:
    record = ODRecord(base.name.replace("1", str(n + 1), 1), index)
    for sub, var in base.subindices.items():
        copy = ODVariable(var.name, index, sub)
        for attr in ("data_type", "access_type", "default", "default_raw", "relative",
                     "pdo_mappable", "min", "max"):  # fmt: skip
            setattr(copy, attr, getattr(var, attr, None))
        record.add_member(copy)
    return record
