"""CanArm against independent, standard-behaving CiA 402 drives (tests/cia402_drives.py).

What a commissioning engineer expects of the connect, the stops and the errors, on drives
with a vendor-like EDS (4 RPDOs / 4 TPDOs, TPDO COB-IDs with bit 30, 0x6007 = 0 and heartbeat
off after power-on). Most tests run on a simulated clock (``SimulatedTime``: the drives, their
timers and the PC's watchdog advance together), so timing is exact and nothing depends on
the load of the machine.
"""

from __future__ import annotations

import dataclasses
import re
import time as wall

import numpy as np
import pytest
from cia402_drives import (
    BOARD_ID,
    DRIVE_IDS,
    Behaviour,
    DriveRack,
    SimulatedTime,
    vendor_eds,
)
from cia402_drives import real_arm_config as drives_config
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.arm import ArmError
from fcra_sim.hardware import HwConfig
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.hw_config import PACKAGE_DIR
from fcra_sim.hardware.timebase import SYSTEM_TIME

VENDOR = 0xAB


@pytest.fixture(scope="module")
def eds(tmp_path_factory):
    """The vendor-like EDS, written once per module."""
    return vendor_eds(
        PACKAGE_DIR / "fcra_drive.eds", tmp_path_factory.mktemp("eds") / "v.eds", VENDOR
    )


def real_arm_config(eds, **drives) -> HwConfig:
    """The independent drives' real-arm config; two missed deadlines stop the arm."""
    return drives_config(eds, max_missed_deadlines=2, **drives)


def rack(hw: HwConfig, timebase, **behaviours: Behaviour) -> DriveRack:
    return DriveRack(
        hw.bus.channel, DRIVE_IDS, hw.drives.eds, timebase,
        board=(BOARD_ID, hw.joint_encoders.eds),
        behaviours={int(k[1:]): b for k, b in behaviours.items()},
    )  # fmt: skip


def test_connect_run_disconnect_wall_clock(eds):
    hw = real_arm_config(eds)
    with rack(hw, SYSTEM_TIME) as drives, CanArm(hw) as arm:
        assert drives.states() == ["OPERATION ENABLED"] * 9
        u = np.linspace(-3, 3, 9)
        sent = arm.send_action(u)
        assert not np.array_equal(sent, u)
        np.testing.assert_array_equal(
            [d.received[-1][1] for d in drives.drives.values()], np.round(u * 60 / 2 / np.pi)
        )
    assert drives.states() == ["QUICK STOP ACTIVE"] * 9


def sim_arm(hw: HwConfig, time: SimulatedTime, **kwargs) -> CanArm:
    return CanArm(hw, timebase=time, **kwargs)


def test_connect_does_not_trip_its_own_watchdog(eds):
    """Drives that boot with heartbeat 0 and take 3 ms per SDO: connecting 9 of them takes
    far longer than the PC's 250 ms consumer time, and must still succeed."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    slow = {f"n{i}": Behaviour(sdo_time=0.003) for i in DRIVE_IDS}
    with rack(hw, time, **slow) as drives, sim_arm(hw, time) as arm:
        assert time.now() - 100.0 > 4 * hw.heartbeat.pc_consumer_time
        for _ in range(20):
            arm.send_action(np.full(9, 2.0))
        assert arm.fault is None
        assert drives.states() == ["OPERATION ENABLED"] * 9


def motion(drives: DriveRack) -> list[float]:
    return [d.velocity() for d in drives.drives.values()]


def test_drives_stop_alone_when_the_pc_dies(eds):
    """0x6007 is 0 (no action) on these drives after power-on: the PC writes 3 (quick stop),
    so when it goes silent every drive ramps down on 0x6085 and holds, within the consumer
    time plus the ramp."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    u = np.full(9, 30.0)
    with rack(hw, time) as drives, sim_arm(hw, time) as arm:
        for _ in range(10):
            arm.send_action(u)
        v0 = np.array(motion(drives))
        np.testing.assert_allclose(v0, 30.0 * 60 / (2 * np.pi), atol=0.5)
        arm.watchdog.stop()  # the PC process dies: no heartbeat, no commands
        silent = time.now()
        stopped = None
        while time.now() - silent < 1.0 and stopped is None:
            time.sleep(0.001)
            if not any(motion(drives)):
                stopped = time.now()
        last_beat = max(d.last_heard(hw.heartbeat.pc_node_id) for d in drives.drives.values())
        states = drives.states()
        torque = [d.torque for d in drives.drives.values()]
        nmt = [d.node.nmt.state for d in drives.drives.values()]
        arm.disconnect()
    qs = hw.drives.ramp_units("quick_stop_deceleration")[0]
    ramp = v0.max() / qs
    consumer, producer = hw.heartbeat.drive_consumer_time, hw.heartbeat.pc_producer_time
    assert stopped is not None and silent - producer <= last_beat <= silent
    # from the PC's last heartbeat: the consumer time, then the quick-stop ramp (1 ms polls)
    assert consumer + ramp <= stopped - last_beat <= consumer + ramp + 0.002
    assert states == ["QUICK STOP ACTIVE"] * 9 and all(torque)  # holding the cables
    assert nmt == ["PRE-OPERATIONAL"] * 9  # 0x1029:01 = 0: no stale PDO acts


def test_a_fault_at_connect_is_reported_not_reset(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time, n24=Behaviour(boot_fault=0x2310)) as drives:
        with pytest.raises(ArmError) as info:
            sim_arm(hw, time).connect()
        assert drives[24].state == "FAULT"
        assert all(d.controlword == 0 for d in drives.drives.values())
    message = str(info.value)
    assert "drive node 24 (motor 3) is in FAULT: error code 0x2310 (Current), error " in message
    assert "reset_faults=True (--reset-faults)" in message


def test_reset_faults_reports_and_resets(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time, n24=Behaviour(boot_fault=0x2310)) as drives:
        with sim_arm(hw, time, reset_faults=True) as arm:
            assert drives.states() == ["OPERATION ENABLED"] * 9
            assert [(i, e[:15]) for i, e in arm.faults_reset] == [(24, "0x2310 (Current")]


def test_a_fault_that_stays_says_why(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time, n22=Behaviour(boot_fault=0x4310, fault_stays=True)):
        with pytest.raises(ArmError, match=r"drive node 22 \(motor 1\) stays in FAULT after a "
                           r"fault reset: error code 0x4310 \(Temperature\)"):  # fmt: skip
            sim_arm(hw, time, reset_faults=True).connect()


def test_statusword_is_read_at_connect(eds):
    """Drives already in profile velocity mode send no statusword TPDO on start; the PC reads
    the state by SDO and enables them."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time, **{f"n{i}": Behaviour(boot_mode=3) for i in DRIVE_IDS}) as drives:
        with sim_arm(hw, time):
            assert drives.states() == ["OPERATION ENABLED"] * 9


def test_tpdo_cob_id_bit_30_is_kept(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    strict = {f"n{i}": Behaviour(require_no_rtr=True) for i in DRIVE_IDS}
    with rack(hw, time, **strict) as drives, sim_arm(hw, time) as arm:
        node = drives[21].node
        cob_ids = [int.from_bytes(node.data_store[0x1800 + n][1], "little") for n in range(4)]
        assert cob_ids[:2] == [(1 << 30) | 0x180 + 21, (1 << 30) | 0x280 + 21]
        assert all(c & (1 << 31) for c in cob_ids[2:])  # TPDO3, TPDO4 off
        assert all(c & (1 << 30) for c in cob_ids)
        arm.send_action(np.ones(9))


def test_a_refused_value_names_the_object_and_the_abort(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time, n27=Behaviour(quick_stop_options=(0, 1, 2))):
        with pytest.raises(ArmError) as info:
            sim_arm(hw, time).connect()
    message = str(info.value)
    assert (
        "drive node 27 (motor 6) refused writing 0x605A:00 (quick stop option code) = 6: "
        "abort 0x06090030: Value range of parameter exceeded" in message
    )
    assert "wiring" not in message


def test_dry_run_leaves_the_drives_disabled(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives:
        with sim_arm(hw, time, dry_run=True) as arm:
            for _ in range(10):
                sent = arm.send_action(np.full(9, 50.0))
            np.testing.assert_array_equal(sent, np.zeros(9))
            assert arm.get_observation().time == pytest.approx(10 * arm.dt)
            assert drives.states() == ["SWITCH ON DISABLED"] * 9
        assert drives.states() == ["SWITCH ON DISABLED"] * 9
        for drive in drives.drives.values():
            assert drive.controlword == 0 and not drive.torque  # no controlword ever came
            assert {v for _, v in drive.received} == {0}  # only the SDO zero at connect


def test_disconnect_holds_and_goes_on_past_a_dead_drive(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives:
        arm = sim_arm(hw, time)
        arm.connect()
        for _ in range(5):
            arm.send_action(np.full(9, 10.0))
        drives[23].kill()
        arm.disconnect()
        others = [d for i, d in drives.drives.items() if i != 23]
        assert [d.state for d in others] == ["QUICK STOP ACTIVE"] * 8
        assert all(d.torque for d in others), [(d.state, d.velocity()) for d in others]
        assert [d.velocity() for d in others] == [0.0] * 8
        assert all(d._get(0x1016, 1) == 0 for d in others)  # consumers off: no late fault
    assert len(arm.disconnect_problems) == 1
    assert "drive node 23 (motor 2) does not answer SDO" in arm.disconnect_problems[0]


def test_send_action_returns_what_the_drives_received(eds):
    """Bit-exact: rpm units, gears, directions; the returned command times the scale is the
    integer each drive received."""
    hw = real_arm_config(
        eds, gear_ratio=(1, 2, 3, 1, 2, 3, 1, 2, 3), direction=(1, -1, 1, -1, 1, -1, 1, 1, -1)
    )
    time = SimulatedTime()
    rng = np.random.default_rng(0)
    with rack(hw, time) as drives, sim_arm(hw, time) as arm:
        scale = hw.drives.velocity_units_per_rad_s()
        for _ in range(30):
            sent = arm.send_action(rng.uniform(-20, 20, 9))
            got = np.array([d.received[-1][1] for d in drives.drives.values()])
            np.testing.assert_array_equal(sent, got / scale)
            np.testing.assert_array_equal(np.round(sent * scale), got)
            np.testing.assert_array_equal(arm.last_command, sent)


def test_identity_is_checked_against_the_config(eds):
    hw = real_arm_config(eds, product_code=0x1234)
    time = SimulatedTime()
    with rack(hw, time), pytest.raises(ArmError) as info:
        sim_arm(hw, time).connect()
    assert (
        "drive node 21 (motor 0) is not the device" in str(info.value)
        and "0x1018:02 (identity: product code) is 0x00000402, drives.product_code says 0x00001234"
        in str(info.value)
    )
    # the project's EDS (vendor 0) on the bus with the vendor's drives: wrong vendor-ID
    expected = dataclasses.replace(hw, drives=dataclasses.replace(hw.drives, product_code=None))
    told = dataclasses.replace(
        expected, drives=dataclasses.replace(expected.drives, eds=PACKAGE_DIR / "fcra_drive.eds")
    )
    with (
        rack(expected, time),
        pytest.raises(
            ArmError,
            match=r"0x1018:01 \(identity: vendor-ID\) "
            r"is 0x000000AB, the EDS fcra_drive.eds says 0x0",
        ),
    ):
        sim_arm(told, time).connect()


def test_missed_deadlines_on_a_simulated_clock(eds):
    """A 42 ms stall of the loop is 2 missed SYNC slots at 20 ms: the arm stops, exactly."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives, sim_arm(hw, time) as arm:
        arm.send_action(np.full(9, 5.0))
        time.sleep(0.042)
        with pytest.raises(ArmError, match="missed its deadline 2 times in a row"):
            arm.send_action(np.full(9, 5.0))
        arm.get_observation()
        assert arm.fault_time is not None
        for drive in drives.drives.values():  # the zeros are on their way (wall clock)
            wait_for(lambda d=drive: d.received[-1][1] == 0)


def wait_for(condition, seconds: float = 5.0) -> None:
    """Wait (wall clock) until ``condition()``, for frames in flight; fail after ``seconds``."""
    end = wall.monotonic() + seconds
    while not condition():
        assert wall.monotonic() < end, "condition not met"
        wall.sleep(0.001)


def test_a_slow_loop_stops_at_its_second_missed_slot(eds):
    """Every call 1.6 periods apart: the first is late once, the second time the arm stops
    (the watchdog notices it during the pause)."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time), sim_arm(hw, time) as arm:
        done = 0
        with pytest.raises(ArmError, match=r"missed its deadline 2 times in a row \(limit 2\)"):
            for k in range(20):
                if k >= 5:
                    time.sleep(1.6 * arm.dt)
                arm.send_action(np.full(9, 5.0))
                done += 1
    assert done == 6 and arm.late_calls == 1


def test_a_pause_at_rest_is_not_a_missed_deadline(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time), sim_arm(hw, time) as arm:
        arm.send_action(np.full(9, 5.0))
        arm.stop()  # the motors stand still: the loop may think for a while
        time.sleep(10 * arm.dt)
        arm.send_action(np.zeros(9))
        time.sleep(10 * arm.dt)
        arm.send_action(np.full(9, 5.0))
        assert arm.fault is None and arm.late_calls == 0


def test_a_silent_drive_is_noticed_after_the_consumer_time(eds):
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives, sim_arm(hw, time) as arm:
        arm.send_action(np.zeros(9))
        drives[25].kill()
        killed = time.now()
        while arm.fault is None and time.now() - killed < 1.0:
            time.sleep(0.001)
        noticed = time.now() - killed
    assert "heartbeat of drive node 25 (motor 4) lost" in arm.fault
    limit, producer = hw.heartbeat.pc_consumer_time, hw.heartbeat.node_producer_time
    assert limit - producer <= noticed <= limit + arm.dt / 4 + 0.001


U_RUN = np.full(9, 10.0)
"""rad/s: every motor moving when a drive stops on its own."""


def running(hw: HwConfig, time: SimulatedTime, drives: DriveRack) -> CanArm:
    """A connected arm after 5 periods of ``U_RUN``."""
    arm = sim_arm(hw, time)
    arm.connect()
    for _ in range(5):
        arm.send_action(U_RUN)
    assert drives.states() == ["OPERATION ENABLED"] * 9
    return arm


DRIVE_EVENTS = {
    "quick-stop input": (lambda d: (d.quick_stop_input(True), d.quick_stop_input(False)),
                         "QUICK STOP ACTIVE", 0x0217, "left OPERATION ENABLED"),
    "switched on": (lambda d: d.drop_to("SWITCHED ON"), "SWITCHED ON", 0x0233,
                    "left OPERATION ENABLED"),
    "disabled": (lambda d: d.drop_to("SWITCH ON DISABLED"), "SWITCH ON DISABLED", 0x0250,
                 "left OPERATION ENABLED"),
    "fault": (lambda d: d.fault(0x2310), "FAULT", 0x0218, "code 0x2310 (Current)"),
}  # fmt: skip
"""A drive leaving OPERATION ENABLED by itself: the event (the quick-stop input pressed and
released at once), the state the drive must keep and its statusword, what the fault says
first (a fault's EMCY comes before its statusword)."""


@pytest.mark.parametrize("event", DRIVE_EVENTS)
@settings(max_examples=3, deadline=None)
@given(stopped=st.sampled_from(DRIVE_IDS), phase=st.floats(0.0, 0.019))
def test_a_drive_that_stops_on_its_own_stays_stopped(eds, event, stopped, phase):
    """The statusword TPDO of a drive that leaves OPERATION ENABLED latches the fault the
    moment it arrives (the simulated clock stands still meanwhile); from then on no drive
    receives a controlword until the disconnect's quick stop, so the drive keeps the state
    it chose, and every other drive is at target 0, holding."""
    inject, keeps, status, says = DRIVE_EVENTS[event]
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives:
        arm = running(hw, time, drives)
        time.sleep(phase)
        marks = {i: len(d.controlwords) for i, d in drives.drives.items()}
        inject(drives[stopped])
        wait_for(lambda: arm.fault is not None)  # no period has passed: the TPDO2 event
        name = f"drive node {stopped} (motor {DRIVE_IDS.index(stopped)})"
        assert name in arm.fault and says in arm.fault
        for _ in range(10):  # the loop carries on for 10 periods: every call is refused
            with pytest.raises(ArmError, match="CanArm stopped: .*" + re.escape(says)) as info:
                arm.send_action(U_RUN)
            time.sleep(arm.dt)
        assert (
            f"{name} left OPERATION ENABLED: it is in {keeps} (statusword 0x{status:04X})"
            in str(info.value)
        )
        others = [d for i, d in drives.drives.items() if i != stopped]
        for drive in others:  # the zeros of the trip are on their way (wall clock)
            wait_for(lambda d=drive: d.received[-1][1] == 0)
        time.sleep(0.01)  # the ramp on 0x6084: 10 rad/s at 1e4 rad/s^2 is 1 ms
        assert drives[stopped].state == keeps
        assert [(d.state, d.torque, d.velocity()) for d in others] == [
            ("OPERATION ENABLED", True, 0.0)
        ] * 8
        assert all(len(d.controlwords) == marks[i] for i, d in drives.drives.items())
        arm.disconnect()
    after = {i: {cw for _, cw in d.controlwords[marks[i] :]} for i, d in drives.drives.items()}
    assert after == {i: {0x000B} for i in DRIVE_IDS}  # only the disconnect's quick stop
    assert drives[stopped].state == (keeps if keeps in ("QUICK STOP ACTIVE", "FAULT")
                                     else "SWITCH ON DISABLED")  # fmt: skip
    assert [d.state for d in others] == ["QUICK STOP ACTIVE"] * 8


def test_a_connect_reports_stopped_drives_and_is_the_restart(eds):
    """An emergency stop pressed on drive 24 while running: the arm stops. A connect with
    it still pressed reports every drive it finds in QUICK STOP ACTIVE, fails naming drive
    24 and leaves the others holding; released, the next connect enables all nine."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives:
        arm = running(hw, time, drives)
        drives[24].quick_stop_input(True)
        wait_for(lambda: arm.fault is not None)
        arm.disconnect()
        assert drives.states() == ["QUICK STOP ACTIVE"] * 9  # the disconnect holds them all
        with pytest.raises(ArmError) as info:
            arm.connect()
        message = str(info.value)
        assert arm.found_stopped == [(i, "QUICK STOP ACTIVE (statusword 0x0217)")
                                     for i in DRIVE_IDS]  # fmt: skip
        assert (
            "did not reach OPERATION ENABLED within 1.0 s: drive node 24 (motor 3) is in "
            "QUICK STOP ACTIVE (statusword 0x0217; its quick-stop input (an emergency stop) "
            "may be open)" in message
        )
        assert (
            "Stopped: the failed connect sent target 0 and quick stop to every drive it had "
            "commanded: in QUICK STOP ACTIVE, holding: drive node 21 (motor 0), " in message
        )
        assert drives.states() == ["QUICK STOP ACTIVE"] * 9
        assert all(d.torque and d._get(0x1016, 1) == 0 for d in drives.drives.values())
        drives[24].quick_stop_input(False)
        with sim_arm(hw, time) as arm:
            assert len(arm.found_stopped) == 9
            assert drives.states() == ["OPERATION ENABLED"] * 9
            arm.send_action(U_RUN)
            assert arm.fault is None


def test_a_refused_connect_holds_every_drive_it_enabled(eds):
    """Drive 27 cannot be enabled (its quick-stop input is open from power-on): the connect
    fails naming it, and the eight drives it did enable end at target 0, holding in QUICK
    STOP ACTIVE, with their heartbeat consumers off."""
    hw = real_arm_config(eds)
    time = SimulatedTime()
    with rack(hw, time) as drives:
        drives[27].quick_stop_input(True)
        with pytest.raises(ArmError) as info:
            sim_arm(hw, time).connect()
        others = [d for i, d in drives.drives.items() if i != 27]
        assert [(d.state, d.torque, d.velocity(), d._get(0x60FF)) for d in others] == [
            ("QUICK STOP ACTIVE", True, 0.0, 0)
        ] * 8
        assert all(d._get(0x1016, 1) == 0 for d in drives.drives.values())
        assert all(d.node.nmt.state == "PRE-OPERATIONAL" for d in drives.drives.values())
        assert drives[27].state == "SWITCH ON DISABLED" and not drives[27].torque
    message = str(info.value)
    assert "drive node 27 (motor 6) is in SWITCH ON DISABLED (statusword 0x0250)" in message
    holding = ", ".join(f"drive node {i} (motor {DRIVE_IDS.index(i)})" for i in DRIVE_IDS)
    holding = holding.replace(", drive node 27 (motor 6)", "")
    assert (
        f"Stopped: the failed connect sent target 0 and quick stop to every drive it had "
        f"commanded: in QUICK STOP ACTIVE, holding: {holding}; in SWITCH ON DISABLED: drive "
        "node 27 (motor 6); the heartbeat consumers it set are off" in message
    )
