"""The twin on the bus (TwinOnBus) as a CiA 301 / CiA 402 device, checked by python canopen's
own master: ``RemoteNode`` / ``BaseNode402``, its SDO client, PDO objects, ``network.nmt`` and
``network.sync``; nothing of ``CanArm``. A raw python-can receiver on the same ``virtual``
channel records every frame the twin sends.

The twin's drive 1 (EDS fcra_drive.eds) and its joint-encoder board (node 10) answer; the
master's SDO round trip to the board is the barrier after which every frame the twin sent in
answer to what came before is on the bus (one receive thread serves all the twin's nodes, in
order).
"""

from __future__ import annotations

import logging
import struct
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcra_sim.hardware import TwinOnBus, load_hw_config
from fcra_sim.hardware.od import state_of

DRIVE, BOARD, PC = 1, 10, 127
TPDO1, TPDO2, RPDO1 = 0x180 + DRIVE, 0x280 + DRIVE, 0x200 + DRIVE
EMCY, HEARTBEAT = 0x80 + DRIVE, 0x700 + DRIVE
SPEED = 8192
"""Target velocity, counts/s (2 rev/s of the motor: 164 counts per 20 ms period)."""
PERIOD = 0.02


def assert_moved(counts: int, periods: int) -> None:
    """The motor ran at about SPEED for ``periods`` SYNC periods (its drive lags a little
    behind a step of the target)."""
    assert 0.6 * periods * SPEED * PERIOD < counts < 1.1 * periods * SPEED * PERIOD, counts


ABORT_NOT_IN_OD = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_INCOMPATIBLE = 0x06040043
ABORT_LENGTH = 0x06070010
ABORT_READ_ONLY = 0x06010002
ABORT_RANGE = 0x06090030
ABORT_STATE = 0x08000022
ABORT_COMMAND = 0x05040001


@dataclass
class Rig:
    """The twin, canopen's master with drive 1 and the board, and a raw frame receiver."""

    twin: TwinOnBus
    network: canopen.Network
    drive: BaseNode402
    board: canopen.RemoteNode
    receiver: can.BusABC

    def __post_init__(self) -> None:
        self.log: list[can.Message] = []

    def settle(self) -> None:
        """Every frame the twin sent in answer to what came before is in the log."""
        self.board.sdo.upload(0x1000, 0)
        self._drain()

    def _drain(self) -> None:
        while (msg := self.receiver.recv(0)) is not None:
            self.log.append(msg)

    def mark(self) -> int:
        self.settle()
        return len(self.log)

    def frames(self, cob_id: int, since: int = 0) -> list[bytes]:
        self._drain()
        return [bytes(m.data) for m in self.log[since:] if m.arbitration_id == cob_id]

    def sync(self, count: int = 1) -> list[int]:
        """``count`` SYNCs, one at a time: the number of TPDO1 frames after each."""
        sent = []
        for _ in range(count):
            mark = self.mark()
            self.network.sync.transmit()
            self.settle()
            sent.append(len(self.frames(TPDO1, mark)))
        return sent

    def enable(self, target: int = 0) -> None:
        """Profile velocity at ``target``, then OPERATION ENABLED (canopen's state machine
        over SDO)."""
        self.drive.sdo[0x6060].raw = 3
        self.drive.sdo[0x60FF].raw = target
        self.drive.state = "OPERATION ENABLED"

    def state(self) -> str:
        return state_of(self.drive.sdo[0x6041].raw)

    def position(self) -> int:
        return self.drive.sdo[0x6064].raw

    def wait_emcy(self, code: int, since: int, timeout: float = 2.0) -> bytes:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for data in self.frames(EMCY, since):
                if struct.unpack_from("<H", data)[0] == code:
                    return data
            time.sleep(0.005)
        raise AssertionError(f"no EMCY 0x{code:04X}; got {self.frames(EMCY, since)}")


@pytest.fixture(scope="module")
def twin() -> TwinOnBus:
    hw = load_hw_config().with_bus(channel=f"conformance-{uuid.uuid4().hex[:8]}")
    return TwinOnBus(hw, seed=0)


@pytest.fixture
def rig(twin: TwinOnBus) -> Iterator[Rig]:
    """The twin powered on with the master listening; a fresh power-on for every test."""
    logging.getLogger("canopen.profiles.p402").setLevel(logging.ERROR)  # SDO fallbacks
    channel = twin.hw.bus.channel
    receiver = can.Bus(interface="virtual", channel=channel)
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # a quick disconnect
    network.connect(interface="virtual", channel=channel)
    drive = BaseNode402(DRIVE, str(twin.hw.drives.eds))
    board = canopen.RemoteNode(BOARD, str(twin.hw.joint_encoders.eds))
    for node in (drive, board):
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 1.0
    twin.start()
    rig = Rig(twin, network, drive, board, receiver)
    try:
        yield rig
    finally:
        twin.close()
        network.disconnect()
        receiver.shutdown()


def abort_code(write) -> int:
    with pytest.raises(SdoAbortedError) as info:
        write()
    return info.value.code


# -- CiA 301: boot-up and NMT -----------------------------------------------------------
def test_power_on_boot_up_pre_operational_switch_on_disabled(rig):
    rig.settle()
    assert rig.frames(HEARTBEAT) == [b"\x00"]  # one boot-up, no heartbeat (0x1017 = 0)
    status = rig.drive.sdo[0x6041].raw
    assert status != 0 and state_of(status) == "SWITCH ON DISABLED"
    rig.drive.sdo[0x1017].raw = 20
    time.sleep(0.1)
    beats = rig.frames(HEARTBEAT)[1:]
    assert len(beats) >= 2 and set(beats) == {b"\x7f"}  # PRE-OPERATIONAL


def _moving(rig: Rig) -> None:
    rig.drive.sdo[0x1017].raw = 20
    rig.drive.sdo[0x6083].raw = 5000
    rig.drive.sdo[0x1800][1].raw = 0x80000000 | TPDO1  # a communication object changed
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    start = rig.position()
    rig.sync(3)
    assert_moved(rig.position() - start, 3)


def _reset_while_moving(rig: Rig, state: str) -> int:
    """The drive moving, then NMT ``state``: it boots up once (one boot-up frame, no
    heartbeat). Returns the frame mark before the reset."""
    _moving(rig)
    mark = rig.mark()
    rig.drive.nmt.state = state
    time.sleep(0.1)  # a heartbeat would show by now
    rig.settle()
    assert rig.frames(HEARTBEAT, mark) == [b"\x00"]
    return mark


def test_reset_node_restores_every_default_and_stops_the_motor(rig):
    mark = _reset_while_moving(rig, "RESET")
    sdo = rig.drive.sdo
    assert sdo[0x1017].raw == 0 and sdo[0x6083].raw == 100000 and sdo[0x60FF].raw == 0
    assert sdo[0x1800][1].raw == TPDO1 and sdo[0x6060].raw == 0
    assert rig.state() == "SWITCH ON DISABLED"
    before = rig.position()
    assert rig.sync(3) == [0, 0, 0]  # PRE-OPERATIONAL: no PDO
    assert rig.position() == before and sdo[0x606C].raw == 0
    sdo[0x1017].raw = 20
    time.sleep(0.1)
    assert rig.frames(HEARTBEAT, mark)[-1] == b"\x7f"


def test_reset_communication_restores_the_communication_objects_only(rig):
    _reset_while_moving(rig, "RESET COMMUNICATION")
    sdo = rig.drive.sdo
    assert sdo[0x1017].raw == 0 and sdo[0x1800][1].raw == TPDO1  # 0x1000-0x1FFF reset
    assert sdo[0x6083].raw == 5000 and sdo[0x6060].raw == 3  # the application's kept
    assert rig.sync(2) == [0, 0]  # PRE-OPERATIONAL


def test_stopped_answers_only_nmt_and_keeps_its_heartbeat(rig):
    rig.drive.sdo[0x1017].raw = 20
    rig.drive.nmt.state = "OPERATIONAL"
    assert rig.sync(1) == [1]
    rig.drive.nmt.state = "STOPPED"
    mark = rig.mark()
    assert rig.sync(2) == [0, 0]  # no PDO
    rig.twin.fault(DRIVE)
    rig.drive.sdo.RESPONSE_TIMEOUT = 0.1
    with pytest.raises(SdoCommunicationError):
        rig.drive.sdo.upload(0x1000, 0)  # no SDO
    time.sleep(0.1)
    assert rig.frames(EMCY, mark) == []  # no EMCY
    assert rig.frames(HEARTBEAT, mark)[-3:] == [b"\x04"] * 3  # the heartbeat says STOPPED
    rig.drive.nmt.state = "PRE-OPERATIONAL"
    rig.drive.sdo.RESPONSE_TIMEOUT = 1.0
    assert state_of(rig.drive.sdo[0x6041].raw) == "FAULT"


def test_nmt_broadcast_and_start_stop(rig):
    rig.network.nmt.state = "OPERATIONAL"  # node id 0: every node
    assert rig.sync(1) == [1]
    rig.board.sdo[0x1017].raw = 20
    time.sleep(0.1)
    assert rig.frames(0x700 + BOARD)[-1] == b"\x05"
    rig.network.nmt.state = "PRE-OPERATIONAL"
    assert rig.sync(1) == [0]


# -- CiA 301: SDO -----------------------------------------------------------------------
def test_segmented_sdo_both_ways_and_standard_aborts(rig):
    name = rig.drive.sdo.upload(0x1008, 0)  # more than 4 bytes: segmented
    assert name.decode() == "FCRA motor drive (CiA 402 profile velocity)"
    rig.drive.sdo.download(0x6083, 0, struct.pack("<I", 123456), force_segment=True)
    assert rig.drive.sdo[0x6083].raw == 123456
    sdo = rig.drive.sdo
    assert abort_code(lambda: sdo.download(0x6083, 0, b"\x01\x02", force_segment=True)) == (
        ABORT_LENGTH
    )
    assert abort_code(lambda: sdo.upload(0x6099, 0)) == ABORT_NOT_IN_OD
    assert abort_code(lambda: sdo.upload(0x1018, 9)) == 0x06090011  # no such sub-index
    assert abort_code(lambda: sdo.download(0x6041, 0, b"\x00\x00")) == ABORT_READ_ONLY


def test_block_sdo_is_refused(rig):
    with pytest.raises(SdoAbortedError) as info:
        with rig.drive.sdo.open(0x6083, 0, "wb", block_transfer=True, size=4) as f:
            f.write(b"\x01\x00\x00\x00")
    assert info.value.code == ABORT_COMMAND


@pytest.mark.parametrize(
    ("index", "subindex", "value"),
    [
        (0x6060, 0, 1),  # profile position: not supported
        (0x6060, 0, 6),  # homing
        (0x6007, 0, 4),
        (0x6007, 0, -1),
        (0x605A, 0, 9),
        (0x605A, 0, -1),
        (0x1029, 1, 3),
        (0x6085, 0, 0),
        (0x1800, 2, 241),  # transmission types 241-253
        (0x1400, 2, 252),
    ],
)
def test_value_out_of_range_aborts(rig, index, subindex, value):
    var = rig.drive.sdo[index] if not subindex else rig.drive.sdo[index][subindex]
    before = var.raw
    assert abort_code(lambda: setattr(var, "raw", value)) == ABORT_RANGE
    assert var.raw == before


RANGES = [
    # (index, subindex, data type bits, signed, accepted values)
    (0x605A, 0, 16, True, range(0, 9)),  # quick stop option code
    (0x6007, 0, 16, True, range(0, 4)),  # abort connection option code
    (0x1029, 1, 8, False, range(0, 3)),  # error behaviour: communication error
    (0x6060, 0, 8, True, (0, 3)),  # modes of operation: none, profile velocity
]


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_a_value_is_taken_exactly_when_in_range(rig, data):
    index, subindex, bits, signed, accepted = data.draw(st.sampled_from(RANGES))
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    value = data.draw(st.one_of(st.sampled_from(list(accepted)), st.integers(low, high)))
    var = rig.drive.sdo[index] if not subindex else rig.drive.sdo[index][subindex]
    before = var.raw
    if value in accepted:
        var.raw = value
        assert var.raw == value
    else:
        assert abort_code(lambda: setattr(var, "raw", value)) == ABORT_RANGE
        assert var.raw == before


# -- CiA 301: PDOs ----------------------------------------------------------------------
def test_pdo_mapping_is_validated(rig):
    sdo = rig.drive.sdo
    # a valid PDO cannot be remapped
    assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60410010)) == ABORT_STATE
    sdo[0x1800][1].raw = 0x80000000 | TPDO1
    # nor while its count is not 0
    assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60410010)) == ABORT_STATE
    sdo[0x1A00][0].raw = 0
    assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60990020)) == ABORT_NOT_IN_OD
    assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60830020)) == ABORT_NOT_MAPPABLE
    assert abort_code(lambda: setattr(sdo[0x1600][1], "raw", 0x60410010)) == ABORT_STATE
    sdo[0x1400][1].raw = 0x80000000 | RPDO1
    sdo[0x1600][0].raw = 0
    # an RPDO cannot write a read-only object
    assert abort_code(lambda: setattr(sdo[0x1600][1], "raw", 0x60410010)) == ABORT_NOT_MAPPABLE
    for k, entry in enumerate((0x60640020, 0x606C0020, 0x60410010), start=1):
        sdo[0x1A00][k].raw = entry
    assert abort_code(lambda: setattr(sdo[0x1A00][0], "raw", 3)) == ABORT_PDO_TOO_LONG  # 80 bits
    sdo[0x1A00][0].raw = 2  # 64 bits
    # a valid PDO's CAN-ID stays
    sdo[0x1800][1].raw = TPDO1
    assert abort_code(lambda: setattr(sdo[0x1800][1], "raw", 0x381)) == ABORT_RANGE


def test_canopen_pdo_save_remaps_and_the_twin_sends_that(rig):
    tpdo = rig.drive.tpdo[1]
    tpdo.read()
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x1001)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    rig.drive.nmt.state = "OPERATIONAL"
    mark = rig.mark()
    rig.sync(1)
    status, register = struct.unpack("<HB", rig.frames(TPDO1, mark)[0])
    assert state_of(status) == "SWITCH ON DISABLED" and register == 0
    tpdo.wait_for_reception(0.5)
    assert tpdo["Statusword"].raw == status


def test_cob_id_valid_bit_and_remap_while_operational(rig):
    sdo = rig.drive.sdo
    rig.drive.nmt.state = "OPERATIONAL"
    assert rig.sync(2) == [1, 1]
    sdo[0x1800][1].raw = 0x80000000 | TPDO1
    assert rig.sync(2) == [0, 0]
    sdo[0x1A00][0].raw = 0
    sdo[0x1A00][1].raw = 0x60410010
    sdo[0x1A00][0].raw = 1
    sdo[0x1800][1].raw = TPDO1
    mark = rig.mark()
    assert rig.sync(2) == [1, 1]
    assert [len(f) for f in rig.frames(TPDO1, mark)] == [2, 2]  # the new mapping


@pytest.mark.parametrize("n", [1, 3, 5])
def test_transmission_type_n_sends_every_nth_sync(rig, n):
    rig.drive.sdo[0x1800][2].raw = n
    rig.drive.nmt.state = "OPERATIONAL"
    sent = rig.sync(2 * n + 1)
    assert sent == [1 if (k + 1) % n == 0 else 0 for k in range(2 * n + 1)]


def test_transmission_type_0_sends_on_sync_after_a_change(rig):
    sdo = rig.drive.sdo
    sdo[0x1801][2].raw = 0  # the statusword TPDO, acyclic synchronous
    rig.drive.nmt.state = "OPERATIONAL"
    mark = rig.mark()
    rig.sync(2)
    assert len(rig.frames(TPDO2, mark)) == 1
    mark = rig.mark()
    sdo[0x6040].raw = 0x06  # READY TO SWITCH ON
    rig.settle()
    assert rig.frames(TPDO2, mark) == []  # not before the SYNC
    rig.sync(2)
    (frame,) = rig.frames(TPDO2, mark)
    assert state_of(struct.unpack_from("<H", frame)[0]) == "READY TO SWITCH ON"


def test_event_driven_tpdo_sends_on_change_only(rig):
    mark = rig.mark()
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(3)
    assert len(rig.frames(TPDO2, mark)) == 1  # the one on entering OPERATIONAL
    rig.enable()
    sent = [struct.unpack("<Hb", f) for f in rig.frames(TPDO2, mark)]
    assert [(state_of(status), mode) for status, mode in sent] == [
        ("SWITCH ON DISABLED", 0), ("SWITCH ON DISABLED", 3), ("READY TO SWITCH ON", 3),
        ("SWITCHED ON", 3), ("OPERATION ENABLED", 3),
    ]  # fmt: skip


def test_synchronous_rpdo_takes_effect_at_the_next_sync(rig):
    rig.drive.sdo[0x1400][2].raw = 1
    rpdo = rig.drive.rpdo[1]
    rpdo.read()
    rig.drive.nmt.state = "OPERATIONAL"
    rpdo["Controlword"].raw = 0x06
    rpdo["Modes of operation"].raw = 3
    rpdo["Target velocity"].raw = 1000
    rpdo.transmit()
    rig.settle()
    assert rig.drive.sdo[0x60FF].raw == 0 and rig.state() == "SWITCH ON DISABLED"
    rig.sync(1)
    assert rig.drive.sdo[0x60FF].raw == 1000 and rig.state() == "READY TO SWITCH ON"


def test_an_rpdo_too_short_is_dropped_with_emcy_8210(rig):
    rig.drive.nmt.state = "OPERATIONAL"
    mark = rig.mark()
    rig.network.send_message(RPDO1, b"\x06\x00\x03")  # 3 of 7 bytes
    rig.wait_emcy(0x8210, mark)
    assert rig.state() == "SWITCH ON DISABLED"


# -- CiA 301: heartbeat consumer, EMCY --------------------------------------------------
def _lose_the_master(rig: Rig) -> bytes:
    """The drive consumes the master's (PC's) heartbeat with a 200 ms timeout, then the
    heartbeat stops: returns the drive's EMCY 0x8130 (heartbeat lost) frame."""
    beat = rig.network.send_periodic(0x700 + PC, [5], 0.02)
    rig.drive.sdo[0x1016][1].raw = (PC << 16) | 200
    time.sleep(0.1)
    mark = rig.mark()
    beat.stop()
    return rig.wait_emcy(0x8130, mark)


def test_heartbeat_consumer_fires_and_rearms_when_the_producer_returns(rig):
    assert abort_code(lambda: setattr(rig.drive.sdo[0x1016][1], "raw", (DRIVE << 16) | 100)) == (
        ABORT_INCOMPATIBLE
    )  # its own id
    first = _lose_the_master(rig)
    assert first[2] & 0x10  # error register: communication
    mark = rig.mark()
    beat = rig.network.send_periodic(0x700 + PC, [5], 0.02)
    rig.wait_emcy(0x0000, mark)  # error reset: the producer is back
    time.sleep(0.1)
    mark = rig.mark()
    beat.stop()
    rig.wait_emcy(0x8130, mark)  # re-armed: it fires again


@pytest.mark.parametrize(
    ("option", "quick_stop", "state"),
    [
        (0, 2, "OPERATION ENABLED"),
        (1, 2, "FAULT"),
        (2, 2, "SWITCH ON DISABLED"),
        (3, 6, "QUICK STOP ACTIVE"),
        (3, 2, "SWITCH ON DISABLED"),
    ],
)
def test_abort_connection_option_when_the_master_is_lost(rig, option, quick_stop, state):
    rig.drive.sdo[0x6007].raw = option
    rig.drive.sdo[0x605A].raw = quick_stop
    rig.drive.sdo[0x1029][1].raw = 2  # to STOPPED: no SDO then
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    _lose_the_master(rig)
    time.sleep(0.05)
    rig.drive.nmt.state = "PRE-OPERATIONAL"
    assert rig.state() == state
    if state == "FAULT":
        assert rig.drive.sdo[0x603F].raw == 0x8130
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(2)
    moving = rig.drive.sdo[0x606C].raw != 0
    assert moving == (state == "OPERATION ENABLED")


def test_communication_error_behaviour_1029(rig):
    for behaviour, nmt in ((0, b"\x7f"), (2, b"\x04"), (1, b"\x05")):
        rig.drive.sdo[0x1029][1].raw = behaviour
        rig.drive.sdo[0x1017].raw = 20
        rig.drive.nmt.state = "OPERATIONAL"
        _lose_the_master(rig)
        time.sleep(0.1)
        assert rig.frames(HEARTBEAT)[-1] == nmt
        rig.drive.nmt.state = "PRE-OPERATIONAL"
        rig.drive.sdo[0x1016][1].raw = 0


def test_fault_emcy_and_fault_reset(rig):
    rig.enable(SPEED)
    mark = rig.mark()
    rig.twin.fault(DRIVE, code=0x2310)
    emcy = rig.wait_emcy(0x2310, mark)
    assert emcy[2] & 0x01 and rig.drive.sdo[0x1001].raw == emcy[2]
    assert rig.state() == "FAULT" and rig.drive.sdo[0x603F].raw == 0x2310
    rig.drive.controlword = 0x00
    rig.drive.controlword = 0x80  # fault reset: the rising edge of bit 7
    assert rig.state() == "SWITCH ON DISABLED" and rig.drive.sdo[0x1001].raw == 0
    rig.wait_emcy(0x0000, mark)


# -- CiA 402 ----------------------------------------------------------------------------
@pytest.mark.parametrize("option", range(9))
def test_quick_stop_option(rig, option):
    rig.drive.sdo[0x605A].raw = option
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(2)
    rig.drive.controlword = 0x02  # quick stop
    rig.sync(1)
    holds = option >= 5
    assert rig.state() == ("QUICK STOP ACTIVE" if holds else "SWITCH ON DISABLED")
    before = rig.position()
    rig.sync(3)
    assert rig.position() == before and rig.drive.sdo[0x606C].raw == 0
    rig.drive.controlword = 0x0F  # enable operation: transition 16 only where it holds
    assert rig.state() == ("OPERATION ENABLED" if holds else "SWITCH ON DISABLED")


def test_a_repeated_quick_stop_keeps_quick_stop_active(rig):
    rig.drive.sdo[0x605A].raw = 6
    rig.enable(SPEED)
    for controlword in (0x02, 0x02, 0x0B, 0x03):  # quick stop, again, with other bits
        rig.drive.controlword = controlword
        assert rig.state() == "QUICK STOP ACTIVE"
    rig.drive.controlword = 0x00  # disable voltage: transition 12
    assert rig.state() == "SWITCH ON DISABLED"


def test_state_machine_transitions(rig):
    sdo = rig.drive.sdo
    steps = [
        (0x06, "READY TO SWITCH ON"),  # 2
        (0x07, "SWITCHED ON"),  # 3
        (0x0F, "OPERATION ENABLED"),  # 4
        (0x07, "SWITCHED ON"),  # 5
        (0x06, "READY TO SWITCH ON"),  # 6
        (0x00, "SWITCH ON DISABLED"),  # 7
        (0x06, "READY TO SWITCH ON"),
        (0x0F, "OPERATION ENABLED"),  # 3 + 4
        (0x06, "READY TO SWITCH ON"),  # 8
        (0x07, "SWITCHED ON"),
        (0x02, "SWITCH ON DISABLED"),  # 10 (quick stop)
        (0x0F, "SWITCH ON DISABLED"),  # no transition
    ]
    for controlword, state in steps:
        sdo[0x6040].raw = controlword
        assert rig.state() == state, f"controlword 0x{controlword:04X}"


def test_halt_stops_and_holds_while_set(rig):
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(2)
    rig.drive.controlword = 0x010F  # halt
    rig.sync(1)
    before = rig.position()
    rig.sync(3)
    status = rig.drive.sdo[0x6041].raw
    assert rig.position() == before and rig.drive.sdo[0x606C].raw == 0
    assert state_of(status) == "OPERATION ENABLED" and status & 0x0400  # target reached
    rig.drive.controlword = 0x0F
    rig.sync(1)
    before = rig.position()
    rig.sync(3)
    assert_moved(rig.position() - before, 3)


def test_target_velocity_written_before_enable_is_kept(rig):
    rig.drive.sdo[0x60FF].raw = SPEED
    rig.drive.sdo[0x6060].raw = 3
    rig.drive.state = "OPERATION ENABLED"
    assert rig.drive.sdo[0x60FF].raw == SPEED
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(1)
    before = rig.position()
    rig.sync(3)
    assert_moved(rig.position() - before, 3)
    assert 0.9 * SPEED < rig.drive.sdo[0x606C].raw < 1.1 * SPEED


def test_canopen_402_master_over_pdos(rig):
    """canopen's BaseNode402 with its own PDO set-up: controlword and target by RPDO1,
    statusword by event TPDO2, position and velocity by TPDO1 on SYNC."""
    drive = rig.drive
    drive.sdo[0x6060].raw = 3
    drive.tpdo.read()
    drive.rpdo.read()
    drive.rpdo[1].clear()
    drive.rpdo[1].add_variable(0x6040)
    drive.rpdo[1].add_variable(0x60FF)
    drive.rpdo[1].trans_type = 255
    drive.rpdo[1].save()
    drive.setup_402_state_machine(read_pdos=False)
    drive.nmt.state = "OPERATIONAL"
    rig.settle()
    assert drive.state == "SWITCH ON DISABLED"  # from the TPDO2 sent on entering OPERATIONAL
    drive.state = "OPERATION ENABLED"
    drive.rpdo[1]["Target velocity"].raw = SPEED
    drive.rpdo[1].transmit()
    rig.sync(4)
    assert drive.tpdo[1]["Velocity actual value"].raw == pytest.approx(SPEED, rel=0.1)
    drive.state = "SWITCH ON DISABLED"
    assert drive.tpdo_values[0x6041] & 0x6F == 0x40


# -- drive-side events ------------------------------------------------------------------
def test_quick_stop_input_stops_the_drive_and_refuses_enable(rig):
    rig.drive.sdo[0x605A].raw = 6
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    rig.sync(2)
    mark = rig.mark()
    rig.twin.quick_stop_input(DRIVE)
    rig.settle()
    (frame,) = rig.frames(TPDO2, mark)  # the drive reports it by itself
    assert state_of(struct.unpack_from("<H", frame)[0]) == "QUICK STOP ACTIVE"
    before = rig.position()
    rig.sync(2)
    assert rig.position() == before
    rig.drive.controlword = 0x0F
    assert rig.state() == "QUICK STOP ACTIVE"  # no enable while the input is active
    rig.twin.quick_stop_input(DRIVE, active=False)
    rig.drive.controlword = 0x0F
    assert rig.state() == "OPERATION ENABLED"  # transition 16 once released


def test_undervoltage_disables_the_drive_until_the_voltage_is_back(rig):
    rig.enable(SPEED)
    mark = rig.mark()
    rig.twin.undervoltage(DRIVE)
    emcy = rig.wait_emcy(0x3220, mark)
    assert emcy[2] & 0x04  # error register: voltage
    status = rig.drive.sdo[0x6041].raw
    assert state_of(status) == "SWITCH ON DISABLED" and not status & 0x10  # no voltage
    rig.drive.sdo[0x6040].raw = 0x06
    rig.drive.sdo[0x6040].raw = 0x0F
    assert rig.state() == "READY TO SWITCH ON"  # cannot switch on
    rig.twin.undervoltage(DRIVE, active=False)
    rig.wait_emcy(0x0000, mark)
    rig.drive.state = "OPERATION ENABLED"


def test_one_twin_period_per_sync(rig):
    rig.enable(SPEED)
    rig.drive.nmt.state = "OPERATIONAL"
    count, t0 = rig.twin.sync_count, rig.twin.sim.data.time
    rig.sync(5)
    assert rig.twin.sync_count - count == 5
    assert rig.twin.sim.data.time - t0 == pytest.approx(5 * PERIOD)
