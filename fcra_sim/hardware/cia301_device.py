"""One CANopen device (CiA 301) on a canopen ``LocalNode``: NMT, SDO, PDO, SYNC, heartbeat
producer and consumer, EMCY, as a device vendor implements them.

canopen's ``LocalNode`` holds the object dictionary (the EDS defaults and what was written)
and serves SDO (expedited and segmented); :class:`Cia301Device` adds what a device does
around it:

- NMT: all commands. Start, stop, enter pre-operational; reset node (the whole object
  dictionary back to its defaults, :meth:`Cia301Device.reset_application`) and reset
  communication (0x1000-0x1FFF back to their defaults): each sends the boot-up message once
  and ends in PRE-OPERATIONAL. In STOPPED the device answers only NMT and keeps its
  heartbeat: no SDO, no PDO, no EMCY.
- SDO: canopen's server; a value outside the EDS's LowLimit / HighLimit aborts 0x06090030
  (e.g. 0x1029:01 beyond 2), and so does what :meth:`Cia301Device.check_write` refuses.
- PDOs: a mapping may be written only while its PDO is invalid (COB-ID bit 31) and its
  count (sub-index 0) is 0; a mapped object must exist (0x06020000) and be mappable in that
  direction (0x06040041), a PDO holds at most 64 bits (0x06040042); a valid PDO's CAN-ID
  cannot change (0x06090030). Transmission types 0-240 (synchronous: a TPDO of type n goes
  out on every n-th SYNC, type 0 on a SYNC after its data changed; an RPDO of type 0-240
  takes effect at the next SYNC), 254 and 255 (on change, an RPDO at once); others abort
  0x06090030. Every write takes effect at once, in any NMT state; PDOs flow only in
  OPERATIONAL.
- Heartbeat producer (0x1017) and consumer (0x1016): a consumer watches its producer from
  the first heartbeat after it was written; on a time-out: EMCY 0x8130, error register bit
  4, :meth:`Cia301Device.on_communication_lost`, then 0x1029:01 (0 pre-operational, 1 no
  change, 2 stopped). The consumer re-arms when the producer is heard again (the error is
  cleared, and an EMCY error reset sent when no other error remains).
- EMCY: :meth:`Cia301Device.raise_error` / :meth:`Cia301Device.clear_error` keep the
  active errors; 0x1001 is derived from them.

Out of scope: LSS, block SDO (a block download aborts 0x05040001), store / restore
(0x1010 / 0x1011), node guarding, RTR-only PDOs (types 252, 253), inhibit times and event
timers.

Threads: every handler runs under the lock of the device's :class:`DeviceBus` (the bus's
receive thread, the consumer timer, the caller of an injected event); the devices of one
process share one.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.pdo import PdoMap
from canopen.sdo import SdoAbortedError

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = (
    0x01, 0x02, 0x80, 0x81, 0x82,
)  # fmt: skip
"""NMT command specifiers (CiA 301)."""
OPERATIONAL, PRE_OPERATIONAL, STOPPED = "OPERATIONAL", "PRE-OPERATIONAL", "STOPPED"
SYNC_COB_ID = 0x80
HEARTBEAT_COB_ID = 0x700
COMMUNICATION_AREA = range(0x1000, 0x2000)
"""The communication objects, reset by NMT reset communication."""

ABORT_NOT_IN_OD = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_INCOMPATIBLE = 0x06040043
ABORT_RANGE = 0x06090030
ABORT_STATE = 0x08000022
"""SDO abort codes (CiA 301): object does not exist, cannot be mapped, the number and length
of the mapped objects exceed the PDO length, general parameter incompatibility, value range
exceeded, not possible in the present device state."""

EMCY_HEARTBEAT = 0x8130
EMCY_PDO_LENGTH = 0x8210
"""EMCY codes: heartbeat (life guard) time-out; a PDO not processed, its length wrong."""
ERROR_GENERIC, ERROR_COMMUNICATION = 0x01, 0x10
"""Error register (0x1001) bits."""

PDO_NOT_VALID = 1 << 31
PDO_EXTENDED_FRAME = 1 << 29
PDO_MAX_BITS = 64
MAPPING_ENTRIES = 8
SYNCHRONOUS_TYPES = range(0, 241)
EVENT_TYPES = (254, 255)


class _DeviceNode(canopen.LocalNode):
    """canopen's local node, with every stored write reported to its device after it is
    stored (the checks run before, as write callbacks)."""

    def __init__(self, device: Cia301Device, node_id: int, dictionary: ObjectDictionary):
        self.device = device
        super().__init__(node_id, dictionary)

    def set_data(
        self, index: int, subindex: int, data: bytes, check_writable: bool = False
    ) -> None:
        super().set_data(index, subindex, data, check_writable)
        self.device._written(index, subindex)


@dataclass(frozen=True)
class DeviceBus:
    """Where devices answer: the canopen network they are nodes of, and the lock every
    handler of every device on it runs under (module docstring, Threads)."""

    network: canopen.Network
    lock: threading.RLock


class Cia301Device:
    """The CANopen device ``node_id`` with the object dictionary ``dictionary`` on ``bus``
    (see the module docstring). Subclasses add the application through the
    hooks :meth:`check_write`, :meth:`written`, :meth:`read`, :meth:`reset_application`,
    :meth:`on_communication_lost`.

    Call :meth:`power_on` once the network is connected; on every SYNC
    :meth:`on_sync_received`, then (once the measured values are latched)
    :meth:`on_sync_transmit`; :meth:`poll` every few ms.

    Attributes:
        node: the canopen ``LocalNode`` (its ``data_store``, ``sdo``, ``tpdo``, ``rpdo``,
            ``nmt``).
        muted: the device sends no synchronous TPDO (fault injection).
        rx_time: the bus timestamp of the RPDO being applied, None outside one.
    """

    def __init__(self, bus: DeviceBus, node_id: int, dictionary: ObjectDictionary):
        self.network = network = bus.network
        self.lock = bus.lock
        self.node = _DeviceNode(self, node_id, dictionary)
        network.add_node(self.node)
        network.unsubscribe(0, self.node.nmt.on_command)
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        network.subscribe(0, self._on_nmt)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.node.add_write_callback(self._check)
        self.node.add_read_callback(self._read)
        self.muted = False
        self.rx_time: float | None = None
        self._errors: dict[str, tuple[int, int]] = {}
        self._sync_counts: dict[int, int] = {}
        self._sent: dict[int, bytes] = {}
        self._pending: dict[int, bytes] = {}
        self._subscribed: dict[int, int] = {}
        self._seen: dict[int, float] = {}
        self._fired: set[int] = set()
        self._listening: set[int] = set()
        for rpdo in self.node.rpdo.map.values():
            rpdo.add_callback(self._on_rpdo)

    @property
    def id(self) -> int:
        return self.node.id

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def dictionary(self) -> ObjectDictionary:
        return self.node.object_dictionary

    # -- hooks of the application -------------------------------------------------------
    def check_write(self, index: int, subindex: int, value: int | bytes) -> None:
        """Raise ``SdoAbortedError`` to refuse writing ``value`` to ``index:subindex``."""

    def written(self, index: int, subindex: int, value: int | bytes) -> None:
        """``value`` was stored at ``index:subindex`` (SDO or RPDO)."""

    def read(self, index: int, subindex: int) -> int | None:
        """The live value of an application object, or None for the stored one."""
        return None

    def reset_application(self) -> None:
        """NMT reset node (and power-on): the application back to its initial state; the
        object dictionary is already back to its defaults."""

    def on_communication_lost(self, why: str) -> None:
        """The device lost its master: ``why`` is ``heartbeat``, ``stopped`` (NMT STOPPED
        entered) or ``reset communication``."""

    # -- object dictionary --------------------------------------------------------------
    def entry(self, index: int, subindex: int = 0) -> ODVariable:
        """The EDS entry ``index:subindex`` (KeyError when absent)."""
        obj = self.dictionary[index]
        return obj if isinstance(obj, ODVariable) else obj[subindex]

    def get(self, index: int, subindex: int = 0) -> int:
        """The value of ``index:subindex`` now (live, else as written, else the EDS's)."""
        return self.entry(index, subindex).decode_raw(self.node.get_data(index, subindex))

    def store(self, index: int, subindex: int, value: int) -> None:
        """Set a value the device itself measured or decided (no checks, no hooks)."""
        data = self.entry(index, subindex).encode_raw(value)
        self.node.data_store.setdefault(index, {})[subindex] = data

    def stored(self, index: int, subindex: int = 0) -> int:
        """The value of ``index:subindex`` as written, else the EDS's (never a live one)."""
        var = self.entry(index, subindex)
        raw = self.node.data_store.get(index, {}).get(subindex)
        if raw is not None:
            return var.decode_raw(raw)
        return var.value if var.value is not None else var.default

    def _read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        if (index, subindex) == (0x1001, 0):
            return self.error_register
        return self.read(index, subindex)

    def _check(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """CiA 301 rules of a write, then the application's (a write callback: it runs
        before the value is stored)."""
        value = od.decode_raw(data)
        if isinstance(value, int) and (
            (od.min is not None and value < od.min) or (od.max is not None and value > od.max)
        ):
            raise SdoAbortedError(ABORT_RANGE)  # outside the EDS's LowLimit / HighLimit
        if 0x1400 <= index <= 0x1BFF:
            self._check_pdo_parameter(index, subindex, value)
        elif index == 0x1016:
            self._check_consumer(subindex, value)
        self.check_write(index, subindex, value)

    def _written(self, index: int, subindex: int) -> None:
        if 0x1400 <= index <= 0x1BFF:
            self._configure_pdo(index & ~0x0200)  # its communication parameter
        elif index == 0x1016:
            self._arm_consumer(self.stored(index, subindex))
        self.written(index, subindex, self.stored(index, subindex))

    # -- NMT ----------------------------------------------------------------------------
    def power_on(self) -> None:
        """Power on: the object dictionary and the application at their defaults,
        boot-up, PRE-OPERATIONAL."""
        with self.lock:
            self._reset(communication_only=False)

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        command, node_id = struct.unpack_from("BB", data)
        if node_id not in (0, self.id):
            return
        with self.lock:
            state = self.nmt_state
            if command == NMT_START:
                self.node.nmt.send_command(NMT_START)
                if state != OPERATIONAL:
                    self._start_pdos()
            elif command == NMT_STOP:
                self.node.nmt.send_command(NMT_STOP)
                if state != STOPPED:
                    self.on_communication_lost("stopped")
            elif command == NMT_PRE_OPERATIONAL:
                self.node.nmt.send_command(NMT_PRE_OPERATIONAL)
            elif command == NMT_RESET_NODE:
                self._reset(communication_only=False)
            elif command == NMT_RESET_COMMUNICATION:
                self._reset(communication_only=True)
                self.on_communication_lost("reset communication")

    def _reset(self, communication_only: bool) -> None:
        """Reset node or communication: the objects back to their defaults, boot-up once,
        then PRE-OPERATIONAL (with the heartbeat of the default 0x1017)."""
        nmt = self.node.nmt
        nmt.stop_heartbeat()
        nmt.send_command(NMT_RESET_NODE)  # INITIALISING (no PDO, no EMCY): the boot-up message
        store = self.node.data_store
        for index in list(store):
            if not communication_only or index in COMMUNICATION_AREA:
                del store[index]
        self._errors.pop("heartbeat", None)
        if not communication_only:
            self._errors.clear()
            self.reset_application()
        self._seen.clear()
        self._fired.clear()
        for pdo in self._pdos():
            self._configure_pdo(pdo.com_record.od.index)
        nmt.send_command(NMT_PRE_OPERATIONAL)  # starts the heartbeat of 0x1017

    def _on_sdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self.lock:
            if self.nmt_state in (PRE_OPERATIONAL, OPERATIONAL):
                self.node.sdo.on_request(can_id, data, timestamp)

    # -- EMCY ---------------------------------------------------------------------------
    @property
    def error_register(self) -> int:
        """0x1001: the bits of the active errors, bit 0 (generic) with any."""
        register = 0
        for _, bits in self._errors.values():
            register |= bits | ERROR_GENERIC
        return register

    def raise_error(self, source: str, code: int, bits: int = 0) -> None:
        """Error ``code`` (register ``bits``) of ``source`` is active: EMCY (not in
        STOPPED)."""
        self._errors[source] = (code, bits)
        self._emcy(code)

    def clear_error(self, source: str) -> None:
        """``source``'s error is gone; an EMCY error reset when no error remains."""
        if self._errors.pop(source, None) is not None and not self._errors:
            self._emcy(0)

    def _emcy(self, code: int) -> None:
        if self.nmt_state in (PRE_OPERATIONAL, OPERATIONAL):
            self.node.emcy.send(code, self.error_register)

    # -- PDOs ---------------------------------------------------------------------------
    def _pdos(self) -> Iterator[PdoMap]:
        yield from self.node.rpdo.map.values()
        yield from self.node.tpdo.map.values()

    def _pdo(self, com_index: int) -> PdoMap:
        return next(p for p in self._pdos() if p.com_record.od.index == com_index)

    def _check_pdo_parameter(self, index: int, subindex: int, value: int) -> None:
        """CiA 301 rules of the PDO communication (0x14xx, 0x18xx) and mapping (0x16xx,
        0x1Axx) parameters."""
        receive = index < 0x1800
        mapping = bool(index & 0x0200)
        com = index & ~0x0200
        valid = not self.stored(com, 1) & PDO_NOT_VALID
        if not mapping:
            if subindex == 1:
                if value & PDO_EXTENDED_FRAME:
                    raise SdoAbortedError(ABORT_RANGE)
                keeps_valid = valid and not value & PDO_NOT_VALID
                if keeps_valid and value & 0x7FF != self.stored(com, 1) & 0x7FF:
                    raise SdoAbortedError(ABORT_RANGE)  # a valid PDO's CAN-ID stays
            elif subindex == 2 and not (value in SYNCHRONOUS_TYPES or value in EVENT_TYPES):
                raise SdoAbortedError(ABORT_RANGE)
            return
        if valid:
            raise SdoAbortedError(ABORT_STATE)
        if subindex == 0:
            if value > MAPPING_ENTRIES:
                raise SdoAbortedError(ABORT_RANGE)
            entries = [self.stored(index, k) for k in range(1, value + 1)]
            for entry in entries:
                self._check_mapped(entry, receive)
            if sum(entry & 0xFF for entry in entries) > PDO_MAX_BITS:
                raise SdoAbortedError(ABORT_PDO_TOO_LONG)
            return
        if self.stored(index, 0) != 0:
            raise SdoAbortedError(ABORT_STATE)
        self._check_mapped(value, receive)

    def _check_mapped(self, entry: int, receive: bool) -> None:
        """A mapping entry (index << 16 | subindex << 8 | bits) names an object that exists,
        may be mapped into a PDO of this direction, and has that length (0: empty)."""
        if entry == 0:
            return
        index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            var = self.entry(index, subindex)
        except KeyError:
            raise SdoAbortedError(ABORT_NOT_IN_OD) from None
        usable = var.writable if receive else var.readable
        if not var.pdo_mappable or not usable:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        if bits != len(var):
            raise SdoAbortedError(ABORT_INCOMPATIBLE)

    def _configure_pdo(self, com_index: int) -> None:
        """PDO ``com_index`` as its parameters now say, at once in any NMT state."""
        pdo = self._pdo(com_index)
        old = self._subscribed.pop(com_index, None)
        if old is not None:
            self.network.unsubscribe(old, pdo.on_message)
        pdo.read()  # from this node's own dictionary; subscribes it when valid
        if pdo.enabled:
            if com_index < 0x1800:
                self._subscribed[com_index] = pdo.cob_id
            else:
                self.network.unsubscribe(pdo.cob_id, pdo.on_message)  # a TPDO is sent only
        self._pending.pop(com_index, None)
        self._sent.pop(com_index, None)
        self._sync_counts[com_index] = 0
        self.publish()

    def _start_pdos(self) -> None:
        for pdo in self._pdos():
            index = pdo.com_record.od.index
            self._sync_counts[index] = 0
            self._sent.pop(index, None)
        self.publish()

    def _on_rpdo(self, pdo: PdoMap) -> None:
        with self.lock:
            if self.nmt_state != OPERATIONAL or not pdo.enabled:
                return
            index = pdo.com_record.od.index
            if len(pdo.data) * 8 < pdo.length:
                self._emcy_pdo_length()
                return
            if pdo.trans_type in SYNCHRONOUS_TYPES:
                self._pending[index] = bytes(pdo.data)
            else:
                self._apply(pdo, bytes(pdo.data), pdo.timestamp)

    def _emcy_pdo_length(self) -> None:
        self.raise_error("pdo length", EMCY_PDO_LENGTH, ERROR_COMMUNICATION)
        self.clear_error("pdo length")

    def _apply(self, pdo: PdoMap, data: bytes, timestamp: float | None) -> None:
        """Write the objects an RPDO carries, in order."""
        self.rx_time = timestamp
        try:
            for var in pdo:
                start, size = var.offset // 8, var.length // 8
                self.node.set_data(var.index, var.subindex, data[start : start + size])
        except SdoAbortedError:
            pass  # a value the object refuses is dropped, as by SDO
        finally:
            self.rx_time = None

    def on_sync_received(self, timestamp: float) -> None:
        """A SYNC arrived: the synchronous RPDOs received since the last one take effect."""
        with self.lock:
            if self.nmt_state != OPERATIONAL:
                return
            for pdo in self.node.rpdo.map.values():
                data = self._pending.pop(pdo.com_record.od.index, None)
                if data is not None and pdo.enabled:
                    self._apply(pdo, data, timestamp)

    def on_sync_transmit(self) -> None:
        """The answer to a SYNC, once the device has latched its values: the synchronous
        TPDOs (type n on every n-th SYNC, type 0 when its data changed), and the
        event-driven ones whose data changed."""
        with self.lock:
            if self.nmt_state != OPERATIONAL:
                return
            for pdo in self.node.tpdo.map.values():
                if self.muted or not pdo.enabled or pdo.trans_type not in SYNCHRONOUS_TYPES:
                    continue
                index = pdo.com_record.od.index
                if pdo.trans_type == 0:
                    self._send(pdo, only_if_changed=True)
                    continue
                self._sync_counts[index] += 1
                if self._sync_counts[index] >= pdo.trans_type:
                    self._sync_counts[index] = 0
                    self._send(pdo, only_if_changed=False)
            self.publish()

    def publish(self) -> None:
        """The event-driven TPDOs (254, 255) whose data changed go out (OPERATIONAL only)."""
        with self.lock:
            if self.nmt_state != OPERATIONAL:
                return
            for pdo in self.node.tpdo.map.values():
                if pdo.enabled and pdo.trans_type in EVENT_TYPES:
                    self._send(pdo, only_if_changed=True)

    def _send(self, pdo: PdoMap, only_if_changed: bool) -> None:
        data = b"".join(self.node.get_data(v.index, v.subindex) for v in pdo)
        index = pdo.com_record.od.index
        if only_if_changed and self._sent.get(index) == data:
            return
        self._sent[index] = data
        self.network.send_message(pdo.cob_id, data)

    # -- heartbeat consumer -------------------------------------------------------------
    def _check_consumer(self, subindex: int, value: int) -> None:
        producer = (value >> 16) & 0x7F
        if subindex == 0 or not value:
            return
        if producer == self.id:
            raise SdoAbortedError(ABORT_INCOMPATIBLE)
        for k in self.dictionary[0x1016].subindices:
            if k not in (0, subindex) and (self.stored(0x1016, k) >> 16) & 0x7F == producer:
                if self.stored(0x1016, k) & 0xFFFF:
                    raise SdoAbortedError(ABORT_INCOMPATIBLE)  # one entry per producer

    def _arm_consumer(self, value: int) -> None:
        """A consumer entry was written: it watches from its producer's next heartbeat."""
        producer = (value >> 16) & 0x7F
        self._seen.pop(producer, None)
        self._fired.discard(producer)
        if producer and producer not in self._listening:
            self._listening.add(producer)
            self.network.subscribe(HEARTBEAT_COB_ID + producer, self._on_heartbeat)

    def _consumers(self) -> Iterator[tuple[int, float]]:
        """(producer node id, time-out s) of each active consumer entry."""
        if 0x1016 not in self.dictionary:
            return
        for k in self.dictionary[0x1016].subindices:
            value = self.stored(0x1016, k) if k else 0
            if value & 0xFFFF and (value >> 16) & 0x7F:
                yield (value >> 16) & 0x7F, (value & 0xFFFF) / 1000

    def _on_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        producer = can_id - HEARTBEAT_COB_ID
        with self.lock:
            self._seen[producer] = time.monotonic()
            if producer in self._fired:  # the producer is back: re-armed
                self._fired.discard(producer)
                self.clear_error("heartbeat")

    def poll(self, now: float) -> None:
        """The heartbeat consumers at ``now`` (``time.monotonic()``)."""
        with self.lock:
            if self.nmt_state not in (PRE_OPERATIONAL, OPERATIONAL, STOPPED):
                return
            for producer, limit in self._consumers():
                seen = self._seen.get(producer)
                if seen is not None and now - seen > limit and producer not in self._fired:
                    self._fired.add(producer)
                    self._heartbeat_lost()

    def _heartbeat_lost(self) -> None:
        self.raise_error("heartbeat", EMCY_HEARTBEAT, ERROR_COMMUNICATION)
        self.on_communication_lost("heartbeat")
        behaviour = self.stored(0x1029, 1) if 0x1029 in self.dictionary else 0
        if behaviour == 0 and self.nmt_state == OPERATIONAL:
            self.node.nmt.send_command(NMT_PRE_OPERATIONAL)
        elif behaviour == 2:
            self.node.nmt.send_command(NMT_STOP)
