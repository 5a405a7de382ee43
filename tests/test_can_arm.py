"""CanArm over python-can's virtual bus against the twin's CANopen nodes (TwinOnBus).

The arm contract, the connect sequence as the drives see it, the scaling, dry run, and a
closed loop that must give the same trajectory as the same seeded SimArm driven directly.
"""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Callable

import numpy as np
import pytest
from arm_contract import ArmContract

from controllers import DDMPC, DDMPCSettings, MPCWeights
from fcra_sim import ArmConfig, ArmError, SimArm
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.hardware import HwConfig, TwinOnBus, load_hw_config
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.twin_on_bus import TwinCanArm
from fcra_sim.twin.model import motor_joint_map

JOINT_LSB = 2 * np.pi / 65536
"""One count of the 16-bit joint encoders, rad."""
MOTOR_LSB = 2 * np.pi / 4096
"""One count of the motor encoders, rad."""


def bench_config(**safety: float) -> HwConfig:
    """The shipped twin config on a fresh virtual channel, with timing limits loose enough
    for a loaded CI machine; ``safety`` sets some of them back (e.g. sync_timeout=0.015)."""
    hw = load_hw_config()
    loose = {
        "sync_timeout": 1.0,
        "max_missed_deadlines": 1000,
        "pc_consumer_time": 3.0,
        "drive_consumer_time": 3.0,
    }
    loose.update(safety)
    bus = dataclasses.replace(
        hw.bus, channel=f"test-{uuid.uuid4().hex[:8]}", sync_timeout=loose["sync_timeout"]
    )
    heartbeat = dataclasses.replace(
        hw.heartbeat,
        pc_consumer_time=loose["pc_consumer_time"],
        drive_consumer_time=loose["drive_consumer_time"],
    )
    safety_cfg = dataclasses.replace(
        hw.safety, max_missed_deadlines=int(loose["max_missed_deadlines"])
    )
    return dataclasses.replace(hw, bus=bus, heartbeat=heartbeat, safety=safety_cfg)


class TestCanArmContract(ArmContract):
    def make_arm(self) -> TwinCanArm:
        return TwinCanArm(bench_config(), payload=0.5, seed=0)


def test_connect_maps_pdos_and_enables_every_drive():
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw) as arm:
        assert twin.drive_states() == ["OPERATION ENABLED"] * 9
        for drive in twin.drives:
            node = drive.node
            assert node.nmt.state == "OPERATIONAL"
            assert node.sdo[0x6061].raw == 3  # profile velocity
            assert node.sdo[0x1017].raw == 50  # heartbeat producer, ms
            assert node.sdo[0x1016][1].raw == (127 << 16) | 3000  # consumes the PC, ms
            # the safe-stop policy: quick stop when the PC is lost, hold in QUICK STOP ACTIVE
            assert node.sdo[0x6007].raw == 3 and node.sdo[0x605A].raw == 6
            assert node.sdo[0x1029][1].raw == 0  # pre-operational on a communication error
            counts_per_rad = 4096 / (2 * np.pi)
            assert node.sdo[0x6083].raw == node.sdo[0x6084].raw == round(1e4 * counts_per_rad)
            assert node.sdo[0x6085].raw == round(2000 * counts_per_rad)
            rpdo, tpdo1, tpdo2 = node.rpdo[1], node.tpdo[1], node.tpdo[2]
            assert [v.index for v in rpdo] == [0x60FF]  # no controlword: see sync_cycle
            assert rpdo.trans_type == 255
            assert [v.index for v in tpdo1] == [0x6064, 0x606C] and tpdo1.trans_type == 1
            assert [v.index for v in tpdo2] == [0x6041, 0x6061] and tpdo2.trans_type == 255
        board = twin.board
        assert [[(v.index, v.subindex) for v in board.tpdo[n]] for n in (1, 2, 3, 4)] == [
            [(0x2000, 1), (0x2000, 2)],
            [(0x2000, 3), (0x2000, 4)],
            [(0x2000, 5), (0x2000, 6)],
            [(0x2001, 0)],
        ]
        assert arm.get_observation().time == 0.0
        assert twin.sync_count == 1  # the first sample; nothing moved
    # the disconnect of the safe-stop policy: drives hold (quick stop), consumer off
    assert twin.drive_states() == ["QUICK STOP ACTIVE"] * 9
    assert all(d.node.sdo[0x1016][1].raw == 0 for d in twin.drives)


def test_observation_is_the_twins_encoders_scaled():
    hw = bench_config()
    with TwinOnBus(hw, payload=1.0, seed=4) as twin, CanArm(hw) as arm:
        u = np.linspace(-20.0, 20.0, 9)
        for _ in range(10):
            arm.send_action(u)
        obs = arm.get_observation()
        sim = twin.sim
        np.testing.assert_allclose(obs.joint_angles, sim.true_joint_angles(), atol=5 * JOINT_LSB)
        np.testing.assert_allclose(obs.motor_angles, sim.true_motor_angles(), atol=MOTOR_LSB)
        np.testing.assert_allclose(obs.motor_angles, u * 10 * arm.dt, rtol=0.15, atol=0.05)
        # velocity actual (0x606C): the last period's motor speed
        np.testing.assert_allclose(arm.motor_velocities, u, rtol=0.1, atol=1.0)
        assert obs.time == pytest.approx(10 * arm.dt)
        # the drives received the commands in counts/s
        np.testing.assert_allclose(twin.target_velocities(), u, atol=2 * np.pi / 4096)


def test_direction_gear_and_offsets_are_undone():
    hw = bench_config()
    drives = dataclasses.replace(
        hw.drives,
        direction=(-1, 1, -1, 1, 1, 1, -1, 1, 1),
        gear_ratio=(3.0,) * 9,
        zero_at_connect=False,
        offset=(1000,) * 9,
    )
    joints = dataclasses.replace(
        hw.joint_encoders, direction=(1, -1, 1, -1, 1, 1), offset=(123, -40000, 0, 7, 0, 5)
    )
    hw = dataclasses.replace(hw, drives=drives, joint_encoders=joints)
    with TwinOnBus(hw, seed=2) as twin, CanArm(hw) as arm:
        # raw counts on the bus differ from the angles...
        assert twin.board.sdo[0x2000][2].raw != 0
        assert twin.drives[0].node.sdo[0x6064].raw == 1000
        u = np.full(9, 10.0)
        for _ in range(5):
            arm.send_action(u)
        obs = arm.get_observation()
        # ...and the arm undoes them (motor quantization is 3x finer behind a 3:1 gear)
        np.testing.assert_allclose(obs.motor_angles, twin.sim.true_motor_angles(), atol=MOTOR_LSB)
        np.testing.assert_allclose(obs.joint_angles, twin.sim.true_joint_angles(), atol=5e-4)
        assert twin.drives[0].node.sdo[0x60FF].raw < 0  # motor 0 counts backwards


def test_dry_run_reads_sensors_and_leaves_drives_disabled():
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin, CanArm(hw, dry_run=True) as arm:
        assert twin.drive_states() == ["SWITCH ON DISABLED"] * 9
        theta0 = arm.get_observation().motor_angles
        u = np.full(9, 50.0)
        for _ in range(5):
            sent = arm.send_action(u)
        np.testing.assert_array_equal(sent, np.zeros(9))
        np.testing.assert_array_equal(arm.last_command, np.zeros(9))
        obs = arm.get_observation()
        assert obs.time == pytest.approx(5 * arm.dt)  # it does read every period
        np.testing.assert_array_equal(obs.motor_angles, theta0)
        assert {v for _, _, v in twin.command_log} == {0.0}  # the SDO zero at connect
        assert twin.drive_states() == ["SWITCH ON DISABLED"] * 9
    assert twin.drive_states() == ["SWITCH ON DISABLED"] * 9


def test_no_device_on_the_bus_is_a_clear_error():
    arm = CanArm(bench_config())
    with pytest.raises(ArmError, match=r"drive node 1 \(motor 0\) does not answer SDO .*wiring"):
        arm.connect()
    assert not arm.connected


def test_board_resolution_must_match_the_config():
    hw = bench_config()
    wrong = dataclasses.replace(
        hw, joint_encoders=dataclasses.replace(hw.joint_encoders, counts_per_rev=4096)
    )
    with TwinOnBus(hw, seed=0), pytest.raises(ArmError, match=r"65536 counts per revolution"):
        CanArm(wrong).connect()


TARGET = np.deg2rad([6.0, -4.0, 3.0, 5.0, -3.0, 2.0])
"""A joint-space set point for the closed loops, rad."""


def proportional() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A proportional joint controller through the tension-neutral motor map."""
    to_motors = motor_joint_map(ArmConfig())
    return lambda u_past, y_past: to_motors @ (3.0 * (TARGET - y_past[-1]))


def ddmpc() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """DDMPC (l = 6, n_ini = 2) on 1500 samples of PRBS data from the twin, paired as the
    controller expects (the output measured after each input). No inverse-model reference
    here, so a small input weight R (weights read with the outputs in rad)."""
    with SimArm(payload=1.0, seed=11) as sim:
        ds = collect_dataset(
            sim, make_excitation("prbs"), 1500, payload=1.0, rng=np.random.default_rng(0)
        )
    weights = MPCWeights(Q=1e4, R=0.01, S=0.01, F=0.01, P=0.1)
    settings = DDMPCSettings(weights=weights, u_min=-200, u_max=200)
    mpc = DDMPC(ds.u[:-1], ds.y[1:], n_ini=2, horizon=6, settings=settings)
    return lambda u_past, y_past: mpc.solve(u_past, y_past, TARGET).command


PAST = 4
"""Rows of rest before a closed loop starts (at least the controller's past window)."""


def closed_loop(arm, controller, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Run ``controller(past inputs, past outputs) -> u`` (the history, oldest first, starting
    with PAST copies of the rest); the joint angles [steps + 1, 6] and the commands sent
    [steps, 9]."""
    ys, us = [arm.get_observation().joint_angles] * PAST, [np.zeros(9)] * PAST
    for _ in range(steps):
        us.append(arm.send_action(controller(np.array(us), np.array(ys))))
        ys.append(arm.get_observation().joint_angles)
    return np.array(ys[PAST - 1 :]), np.array(us[PAST:])


@pytest.mark.parametrize("make_controller", [proportional, ddmpc], ids=["P", "DDMPC"])
def test_closed_loop_over_can_tracks_as_on_simarm(make_controller):
    controller = make_controller()
    steps = 60
    with SimArm(payload=1.0, seed=7) as sim:
        y_sim, u_sim = closed_loop(sim, controller, steps)
    controller = make_controller()  # a fresh one: DDMPC warm-starts from its last solution
    with TwinCanArm(bench_config(), payload=1.0, seed=7) as arm:
        y_can, u_can = closed_loop(arm, controller, steps)
    # it tracks: the error shrinks to a fraction of the step
    assert np.max(np.abs(y_can[-1] - TARGET)) < 0.3 * np.max(np.abs(TARGET))
    # the same trajectory up to the encoders' and the velocity unit's quantization
    assert np.max(np.abs(y_can - y_sim)) <= 4 * JOINT_LSB
    np.testing.assert_allclose(u_can, u_sim, atol=0.5)


def test_reconnect_after_a_fault_needs_an_explicit_reset():
    hw = bench_config()
    with TwinOnBus(hw, seed=0) as twin:
        arm = CanArm(hw)
        with arm:
            arm.send_action(np.full(9, 5.0))
            twin.fault(2)
            with pytest.raises(ArmError, match="EMCY from drive node 2"):
                for _ in range(50):
                    arm.send_action(np.full(9, 5.0))
        with pytest.raises(ArmError, match=r"drive node 2 \(motor 1\) is in FAULT: error code "
                           r"0x2310 \(Current\).*--reset-faults"):  # fmt: skip
            arm.connect()
        assert twin.drive_states()[1] == "FAULT"
        arm = CanArm(hw, reset_faults=True)
        with arm:  # reported, then reset on the way to OPERATION ENABLED
            assert arm.fault is None
            assert [(i, e[:6]) for i, e in arm.faults_reset] == [(2, "0x2310")]
            assert twin.drive_states() == ["OPERATION ENABLED"] * 9
            arm.send_action(np.full(9, 5.0))
            np.testing.assert_allclose(twin.target_velocities(), 5.0, atol=2e-3)
