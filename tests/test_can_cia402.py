"""CanArm against independent, standard-behaving CiA 402 drives (tests/cia402_drives.py).

What a commissioning engineer expects of the connect, the stops and the errors, on drives
with a vendor-like EDS (4 RPDOs / 4 TPDOs, TPDO COB-IDs with bit 30, 0x6007 = 0 and heartbeat
off after power-on). Most tests run on a simulated clock (``SimulatedTime``: the drives, their
timers and the PC's watchdog advance together), so timing is exact and nothing depends on
the load of the machine.
"""

from __future__ import annotations

import dataclasses
import uuid

import numpy as np
import pytest
from cia402_drives import Behaviour, DriveRack, SimulatedTime, vendor_eds

from fcra_sim.arm import ArmError
from fcra_sim.can_arm import CanArm
from fcra_sim.hardware import HwConfig, load_hw_config
from fcra_sim.hardware.hw_config import PACKAGE_DIR
from fcra_sim.hardware.timebase import SYSTEM_TIME

DRIVE_IDS = list(range(21, 30))
BOARD_ID = 30
VENDOR = 0xAB


@pytest.fixture(scope="module")
def eds(tmp_path_factory):
    """The vendor-like EDS, written once per module."""
    return vendor_eds(PACKAGE_DIR / "fcra_drive.eds", tmp_path_factory.mktemp("eds") / "v.eds", VENDOR)


def real_arm_config(eds, **drives) -> HwConfig:
    """docs/hardware.md's real-arm timing (consumers 250 ms, sync_timeout 15 ms but loose
    here: wall-clock SYNC waits run on a loaded machine) on a fresh virtual channel, rpm
    units (velocity_units_per_rev_s = 60) on these drives."""
    hw = load_hw_config()
    return dataclasses.replace(
        hw,
        bus=dataclasses.replace(hw.bus, channel=f"cia-{uuid.uuid4().hex[:8]}", sync_timeout=1.0),
        heartbeat=dataclasses.replace(hw.heartbeat, drive_consumer_time=0.25, pc_consumer_time=0.25),
        safety=dataclasses.replace(hw.safety, max_missed_deadlines=2),
        drives=dataclasses.replace(
            hw.drives, eds=eds, node_ids=tuple(DRIVE_IDS), velocity_units_per_rev_s=(60.0,) * 9,
            counts_per_rev=(60,) * 9, **drives,
        ),
        joint_encoders=dataclasses.replace(hw.joint_encoders, node_id=BOARD_ID),
    )  # fmt: skip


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
