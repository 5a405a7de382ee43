"""Fault injection over the virtual bus: in each fault every drive is commanded to zero
before the twin advances again, the error says what happened, and the recording survives.
(The timing rules themselves -- missed deadlines, a silent node, a pause at rest -- are
tested on a simulated clock in tests/test_can_cia402.py.)

No wall-clock margins: the twin moves only on SYNC, so its time is the SYNCs it answered.
The twin logs every target velocity a drive receives with the time its frame went on the
bus (``TwinOnBus.command_log``), and every SYNC (``sync_log``); ``CanArm.fault_time`` is when
the arm decided to stop. "Zero at once" means no SYNC went out between that decision and
each drive's zero: the motors never ran another period on the old command. Frames arrive in
the order they were sent, so an event the twin sends before a SYNC is seen before that
SYNC's sample: the step it falls in is the step that raises.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import signal
import time
from collections.abc import Callable

import numpy as np
import pytest
from test_can_arm import bench_config

from fcra_sim import ArmError, datasets
from fcra_sim.hardware import TwinOnBus, od
from fcra_sim.hardware.can_arm import CanArm

PERIOD = 0.02
CLOCKS = 0.002
"""s: timeouts run on time.monotonic(), frame stamps on time.time()."""
DELIVERY = 5.0
"""s: the most a wait for the twin's receive thread to log a frame may take (it ends as
soon as the frame is logged; only a hung thread reaches it)."""
U = np.array([20.0, -10.0, -10.0, 10.0, -5.0, -5.0, 4.0, -2.0, -2.0])
"""A gentle motion: cable 0 of each joint pulled, the other two released, rad/s."""
AT = 5
"""The step before which a fault is injected."""
QUICK_STOP_HELD = 0x0617
"""Statusword of a twin drive in QUICK STOP ACTIVE (bits 0-6 0x17: CiA 402 x00x 0111 with
voltage enabled), remote (bit 9), target reached (bit 10: its motor is at 0 by the next
SYNC)."""
DISABLED_NO_VOLTAGE = 0x0240
"""Statusword of a twin drive in SWITCH ON DISABLED (0x50) with its DC link gone (bit 4
voltage enabled clear), remote (bit 9)."""


def run_until(arm: CanArm, inject: Callable[[], None], at: int = AT, steps: int = 100):
    """Drive ``U``; call ``inject`` before step ``at``; record (observation, sent) per step
    until the arm raises. Returns the records and the exception."""
    records = []
    with pytest.raises(ArmError) as info:
        for k in range(steps):
            obs = arm.get_observation()
            if k == at:
                inject()
            records.append((obs, arm.send_action(U)))
    return records, info.value


def assert_every_drive_zeroed(twin: TwinOnBus, since: float, motors=range(9)):
    """Each drive got target 0 after ``since`` with no SYNC in between (the twin never
    advanced on the old command), and nothing else after."""

    def after(motor: int) -> list[tuple[float, float]]:
        return [(t, v) for t, m, v in list(twin.command_log) if m == motor and t >= since]

    deadline = time.monotonic() + DELIVERY
    while not all(any(v == 0.0 for _, v in after(m)) for m in motors):
        assert time.monotonic() < deadline, "the twin logged no zero after the fault"
        time.sleep(0.005)
    for motor in motors:
        commands = after(motor)
        first_zero = next(t for t, v in commands if v == 0.0)
        syncs = [t for t in twin.sync_log if since <= t <= first_zero]
        assert not syncs, f"motor {motor}: {len(syncs)} SYNC(s) before its zero"
        assert commands[-1][1] == 0.0, f"motor {motor}: last command {commands[-1][1]} rad/s"


def syncs_after(twin: TwinOnBus, t: float) -> int:
    """SYNCs the twin answered since ``t`` (``time.time()``): periods it advanced."""
    return sum(s >= t for s in twin.sync_log)


def assert_recording_kept(arm: CanArm, records, tmp_path):
    """Every completed step is in the recording, the last sample is still readable, and the
    recording saves as a dataset."""
    times = np.array([obs.time for obs, _ in records])
    np.testing.assert_allclose(times, PERIOD * np.arange(len(records)), atol=1e-9)
    last = arm.get_observation()
    assert round(last.time / PERIOD) in (len(records), len(records) + 1)
    ds = datasets.Dataset(
        u=[sent for _, sent in records],
        y=[obs.joint_angles for obs, _ in records],
        motor_angles=[obs.motor_angles for obs, _ in records],
        time=times,
        payload=0.0,
        dt=PERIOD,
        meta={"source": "can"},
    )
    back = datasets.load(datasets.save(ds, tmp_path / "partial.npz"))
    assert back.n_samples == len(records) > 0


def test_an_emcy_stops_the_arm(tmp_path):
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        sent = {}

        def inject():
            sent["t"] = time.time()
            twin.fault(3, code=0x2310)

        records, error = run_until(arm, inject)
        assert isinstance(error, ArmError)
        assert "EMCY from drive node 3 (motor 2): code 0x2310 (Current)" in str(error)
        assert len(records) == AT  # the EMCY went out before the SYNC of that step
        assert arm.fault_time >= sent["t"]
        assert_every_drive_zeroed(twin, arm.fault_time)
        assert twin.drive_states()[2] == "FAULT"
        assert_recording_kept(arm, records, tmp_path)


def test_a_frame_that_never_arrives(tmp_path):
    hw = bench_config(sync_timeout=0.5)  # 15 ms on a real-time PC; this one is loaded
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        muted = {}

        def inject():
            muted["t"] = time.time()
            twin.mute(10)

        records, error = run_until(arm, inject)
        assert isinstance(error, ArmError)
        assert "not answered within 500 ms by" in str(error)
        assert "joint-encoder board (node 10) TPDO1" in str(error)
        assert len(records) == AT
        assert syncs_after(twin, muted["t"]) == 1  # no SYNC after the one left unanswered
        assert arm.fault_time - twin.sync_log[-1] >= 0.5 - CLOCKS  # it waited its timeout
        assert_every_drive_zeroed(twin, arm.fault_time)
        assert_recording_kept(arm, records, tmp_path)


def test_a_nan_command(tmp_path):
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        bad = U.copy()
        bad[4] = np.nan
        for _ in range(5):
            arm.send_action(U)
        t0 = time.time()
        with pytest.raises(ValueError, match=r"non-finite command at motors \[4\]"):
            arm.send_action(bad)
        assert_every_drive_zeroed(twin, t0)
        # not a latched fault: the loop may go on
        assert arm.fault is None
        arm.send_action(np.zeros(9))


@pytest.fixture
def sigint_raises():
    """Python's own Ctrl-C handler, also where the tests run with SIGINT ignored (a background
    job of a non-interactive shell inherits SIG_IGN, and Python then installs none)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_stops_the_motors_before_exit(sigint_raises):
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin:
        t0 = {}

        def interrupt():
            t0["t"] = time.time()
            signal.raise_signal(signal.SIGINT)

        with pytest.raises(KeyboardInterrupt), CanArm(hw) as arm:
            for k in range(100):
                if k == 5:
                    interrupt()
                arm.send_action(U)
        assert_every_drive_zeroed(twin, t0["t"])
        assert twin.drive_states() == ["QUICK STOP ACTIVE"] * 9  # stopped, holding


def test_drives_stop_when_the_pc_goes_silent():
    hw = bench_config(drive_consumer_time=0.25)
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        for _ in range(3):
            arm.send_action(U)
        t0 = time.time()
        arm.watchdog.stop()  # the PC's watchdog and heartbeat die (a hung process)
        while arm.fault is None and time.time() - t0 < 3.0:
            time.sleep(0.01)
        assert "code 0x8130 (Monitoring)" in arm.fault
        # not before the drives' consumer time from the PC's last heartbeat (50 ms period)
        assert arm.fault_time - t0 >= 0.25 - 0.05 - CLOCKS
        while twin.drive_states() != ["QUICK STOP ACTIVE"] * 9 and time.time() - t0 < 3.0:
            time.sleep(0.01)  # the first EMCY stopped the arm; the others are on their way
        assert twin.drive_states() == ["QUICK STOP ACTIVE"] * 9  # 0x6007 = 3, holding
        np.testing.assert_array_equal(twin.target_velocities(), np.zeros(9))
        with pytest.raises(ArmError, match="EMCY from drive node"):
            arm.send_action(U)


def test_encoder_fault_and_joint_limit_stop_the_arm():
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        _, error = run_until(arm, lambda: twin.break_encoder(2))
        assert "joint-encoder board (node 10) reports status 0x0004 (encoder fault: beta_3)" in str(
            error
        )
    tight = bench_config()
    tight = dataclasses.replace(
        tight, joint_encoders=dataclasses.replace(tight.joint_encoders, max_angle=0.01)
    )
    with TwinOnBus(tight, seed=0) as twin, CanArm(tight) as arm:
        _, error = run_until(arm, lambda: None, steps=200)
        assert "beyond its limit 0.01 rad" in str(error)
        assert_every_drive_zeroed(twin, arm.fault_time)


def test_a_drive_that_reboots(tmp_path):
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        records, error = run_until(arm, lambda: twin.reboot(7))
        assert "drive node 7 (motor 6) left OPERATIONAL: its heartbeat says INITIALISING" in str(
            error
        )
        others = [m for m in range(9) if m != 6]
        assert_every_drive_zeroed(twin, arm.fault_time, motors=others)
        assert twin.target_velocities()[6] == 0.0  # it came back stopped
        assert_recording_kept(arm, records, tmp_path)


def quick_stop_pulse(twin: TwinOnBus, node_id: int) -> Callable[[], None]:
    """An emergency-stop chain opened and closed at once on drive ``node_id``."""

    def inject():
        twin.quick_stop_input(node_id)
        twin.quick_stop_input(node_id, active=False)

    return inject


def test_a_quick_stop_input_pulse_latches_and_the_drive_stays_stopped(tmp_path, caplog):
    hw = bench_config()
    drive = 4  # motor 3
    others = [m for m in range(9) if m != 3]
    with TwinOnBus(hw, seed=0) as twin:
        with CanArm(hw) as arm:
            records, error = run_until(arm, quick_stop_pulse(twin, drive))
            # latched from the statusword TPDO2 the drive sent before that step's SYNC
            assert len(records) == AT
            assert syncs_after(twin, arm.fault_time) == 0  # the twin ran no period after it
            held = (
                "drive node 4 (motor 3) left OPERATION ENABLED: it is in QUICK STOP ACTIVE "
                f"(statusword 0x{QUICK_STOP_HELD:04X})"
            )
            assert held in str(error)
            assert_every_drive_zeroed(twin, arm.fault_time, motors=others)
            # the input is closed again, yet the drive keeps its stop: the PC sent it no
            # controlword (0x605A = 6 would let "enable operation" resume it, transition 16)
            for _ in range(3):
                with pytest.raises(ArmError, match=re.escape(held)):
                    arm.send_action(U)
            assert twin.drives[3].controlword == od.CW_ENABLE_OPERATION  # the connect's
            assert twin.drive_states() == (
                ["OPERATION ENABLED"] * 3 + ["QUICK STOP ACTIVE"] + ["OPERATION ENABLED"] * 5
            )
            np.testing.assert_array_equal(twin.target_velocities(), np.zeros(9))  # holding
            assert_recording_kept(arm, records, tmp_path)
        # the disconnect held every drive; a connect is the deliberate restart: it names
        # each drive it finds in QUICK STOP ACTIVE (maybe an emergency stop), then enables
        with caplog.at_level(logging.WARNING), CanArm(hw) as arm:
            assert arm.found_stopped == [
                (node, f"QUICK STOP ACTIVE (statusword 0x{QUICK_STOP_HELD:04X})")
                for node in range(1, 10)
            ]
            assert "drive node 4 (motor 3) in QUICK STOP ACTIVE" in caplog.text
            assert twin.drive_states() == ["OPERATION ENABLED"] * 9
            arm.send_action(U)
            np.testing.assert_allclose(twin.target_velocities(), U, atol=2e-3)


def test_a_connect_refuses_a_drive_whose_quick_stop_input_is_open():
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin:
        with CanArm(hw):
            pass  # every drive now holds in QUICK STOP ACTIVE
        twin.quick_stop_input(7)  # motor 6: an emergency stop pressed meanwhile
        arm = CanArm(hw)
        with pytest.raises(
            ArmError,
            match=r"drive node 7 \(motor 6\) is in QUICK STOP ACTIVE \(statusword 0x0617; "
            r"its quick-stop input \(an emergency stop\) may be open\)",
        ):
            arm.connect()
        assert not arm.connected
        assert (7, "QUICK STOP ACTIVE (statusword 0x0617)") in arm.found_stopped
        # the failed connect held what it enabled: no drive left running
        assert twin.drive_states() == ["QUICK STOP ACTIVE"] * 9
        np.testing.assert_array_equal(twin.target_velocities(), np.zeros(9))
        assert all(d.node.sdo[0x1016][1].raw == 0 for d in twin.drives)  # consumers off
        twin.quick_stop_input(7, active=False)  # released: the next connect restarts it
        with CanArm(hw) as arm:
            assert twin.drive_states() == ["OPERATION ENABLED"] * 9


def test_an_undervoltage_stops_the_arm(tmp_path):
    hw = bench_config()
    others = [m for m in range(9) if m != 1]
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        records, error = run_until(arm, lambda: twin.undervoltage(2))
        assert len(records) == AT  # its EMCY and statusword came before that step's sample
        assert "EMCY from drive node 2 (motor 1): code 0x3220" in str(error)
        assert (
            "drive node 2 (motor 1) left OPERATION ENABLED: it is in SWITCH ON DISABLED "
            f"(statusword 0x{DISABLED_NO_VOLTAGE:04X})"
        ) in str(error)
        assert_every_drive_zeroed(twin, arm.fault_time, motors=others)
        twin.undervoltage(2, active=False)  # the voltage is back; the drive stays disabled
        with pytest.raises(ArmError, match="SWITCH ON DISABLED"):
            arm.send_action(U)
        states = twin.drive_states()
        assert states[1] == "SWITCH ON DISABLED" and twin.drives[1].demand == 0
        assert [states[m] for m in others] == ["OPERATION ENABLED"] * 8
        np.testing.assert_array_equal(twin.target_velocities(), np.zeros(9))
        assert_recording_kept(arm, records, tmp_path)


def stall_once(twin: TwinOnBus, index: int, seconds: float) -> None:
    """The board's SDO server answers the first write of ``index`` ``seconds`` late, as when
    a full garbage collection of the twin's process (0.1 s of CPU) runs on a loaded machine:
    it holds the receive thread that answers every SDO of the twin."""
    board = twin.encoder_board
    written = board.written
    stalled = []

    def slow(i: int, subindex: int, value: int | bytes) -> None:
        if i == index and not stalled:
            stalled.append(i)
            time.sleep(seconds)
        written(i, subindex, value)

    board.written = slow


@pytest.mark.parametrize("sdo_timeout", [0.3, None], ids=["canopen-default", "twin-config"])
def test_an_sdo_answer_stalled_half_a_second(sdo_timeout):
    hw = bench_config()
    if sdo_timeout is not None:
        hw = dataclasses.replace(hw, bus=dataclasses.replace(hw.bus, sdo_timeout=sdo_timeout))
    with TwinOnBus(hw, seed=0) as twin:
        stall_once(twin, 0x1801, 0.5)  # the board's TPDO2, configured last at connect
        arm = CanArm(hw)
        if sdo_timeout is None:  # the twin config's 1 s covers it
            with arm:
                assert all(n.sdo.RESPONSE_TIMEOUT == 1.0 for n in (*arm.drives, arm.board))
                arm.send_action(U)
            return
        with pytest.raises(
            ArmError,
            match=r"joint-encoder board \(node 10\) does not answer SDO \(the configuration of "
            r"TPDO2 .* within bus.sdo_timeout = 0.3 s\)",
        ):
            arm.connect()
