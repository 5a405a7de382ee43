"""The hardware config TOML: the shipped file, scaling, and errors that name file and field."""

from __future__ import annotations

import numpy as np
import pytest

from fcra_sim import SimArm
from fcra_sim.hardware import DEFAULT_CONFIG, HwConfigError, load_hw_config, make_arm
from fcra_sim.hardware.hw_config import PACKAGE_DIR
from fcra_sim.hardware.twin_on_bus import TwinCanArm


def write(tmp_path, text: str):
    path = tmp_path / "arm.toml"
    path.write_text(text)
    return path


def test_shipped_config_is_the_twin_on_virtual():
    hw = load_hw_config()
    assert hw.source == DEFAULT_CONFIG
    assert (hw.bus.interface, hw.bus.period) == ("virtual", 0.02)
    assert hw.drives.node_ids == tuple(range(1, 10)) and hw.joint_encoders.node_id == 10
    assert hw.n_motors == 9 and hw.n_joints == 6
    assert hw.drives.eds == PACKAGE_DIR / "fcra_drive.eds"
    assert hw.joint_encoders.eds.is_file()
    # 4096 counts/rev on a direct drive: one count = 2 pi / 4096 rad
    np.testing.assert_allclose(1 / hw.drives.counts_per_rad(), 2 * np.pi / 4096)
    np.testing.assert_allclose(1 / hw.joint_encoders.counts_per_rad(), 2 * np.pi / 65536)


def test_scalars_broadcast_lists_stay_and_signs_apply(tmp_path):
    path = write(
        tmp_path,
        """
[drives]
node_ids = [11, 12, 13, 14, 15, 16]
direction = [1, -1, 1, -1, 1, 1]
gear_ratio = 5.0
counts_per_rev = 1000
velocity_units_per_rev_s = 60   # rpm
[joint_encoders]
node_id = 20
direction = [1, 1, -1, 1]
offset = [0, 10, 20, 30]
""",
    )
    hw = load_hw_config(path)
    assert hw.n_motors == 6 and hw.n_joints == 4
    assert hw.drives.gear_ratio == (5.0,) * 6
    assert hw.drives.max_velocity == (200.0,) * 6  # default, one per drive
    np.testing.assert_allclose(hw.drives.counts_per_rad()[:2] * 2 * np.pi, [5000, -5000])
    # rpm: 1 rad/s of motor angle is 5 * 60 / (2 pi) rpm at the encoder shaft
    np.testing.assert_allclose(hw.drives.velocity_units_per_rad_s()[0], 300 / (2 * np.pi))
    assert hw.joint_encoders.counts_per_rad()[2] < 0


def test_ramps_and_identity(tmp_path):
    path = write(
        tmp_path,
        """
[drives]
velocity_units_per_rev_s = 60   # rpm
gear_ratio = 2.0
quick_stop_deceleration = 100.0
vendor_id = 0xAB
[safety]
abort_connection_option = 1
""",
    )
    hw = load_hw_config(path)
    # 100 rad/s^2 of motor angle behind a 2:1 gear, in rpm/s: 100 * 2 * 60 / (2 pi)
    assert hw.drives.ramp_units("quick_stop_deceleration") == [round(12000 / (2 * np.pi))] * 9
    assert hw.drives.vendor_id == 0xAB and hw.drives.product_code is None  # None: the EDS's
    assert hw.safety.abort_connection_option == 1 and hw.safety.quick_stop_option == 6


def test_eds_relative_to_the_config_first(tmp_path):
    (tmp_path / "my_drive.eds").write_text((PACKAGE_DIR / "fcra_drive.eds").read_text())
    hw = load_hw_config(write(tmp_path, '[drives]\neds = "my_drive.eds"\n'))
    assert hw.drives.eds == (tmp_path / "my_drive.eds").resolve()


@pytest.mark.parametrize(
    "text, message",
    [
        ("[bus]\nperiod = 0\n", "bus.period: must be positive, got 0.0"),
        ("[bus]\nbitrate = 1e6\n", None),  # a whole float is fine
        ("[bus]\nbitrate = 1.5\n", "bus.bitrate: must be an integer, got 1.5"),
        ('[bus]\nperiod = "fast"\n', "bus.period: must be a number, got 'fast'"),
        ("[bus]\nspeed = 1\n", "bus.speed: unknown field"),
        ("[motors]\n", "unknown sections ['motors']"),
        (
            "[drives]\ndirection = [1, 1, 0, 1, 1, 1, 1, 1, 1]\n",
            "drives.direction[2]: must be +1 or -1, got 0",
        ),
        (
            "[drives]\nmax_velocity = [1, 2]\n",
            "drives.max_velocity: needs one value per drive (9), got 2",
        ),
        (
            "[drives]\nnode_ids = [1, 2, 3, 4]\n",
            "drives.node_ids: needs 3 drives per segment, got 4",
        ),
        ("[drives]\nnode_ids = [1, 2, 3, 4, 5, 6, 7, 8, 10]\n", "node ids [10] used twice"),
        ("[drives]\nnode_ids = [0, 2, 3, 4, 5, 6, 7, 8, 9]\n", "must be in 1..127"),
        ('[drives]\neds = "nowhere.eds"\n', "drives.eds: EDS file 'nowhere.eds' not found"),
        ("[drives]\nzero_at_connect = 1\n", "drives.zero_at_connect: must be true or false"),
        ("[joint_encoders]\ndirection = [1, 1]\n", "needs 2 joint angles per 3 drives (6), got 2"),
        (
            "[heartbeat]\npc_consumer_time = 0.01\n",
            "heartbeat.pc_consumer_time (0.01 s) must be longer than heartbeat.node_producer_time",
        ),
        ("[bus]\noptions = 3\n", "bus.options: must be a table"),
        ("[drives]\ngear_ratio = 1e6\n", "drives.max_velocity[0]: 200.0 rad/s is 1.3e+11"),
        ("[bus\n", "not valid TOML"),
        ("[safety]\nquick_stop_option = 9\n", "safety.quick_stop_option: must be in -32768..8"),
        ("[safety]\ncommunication_error = 3\n", "safety.communication_error: must be in 0..2"),
        (
            "[drives]\nquick_stop_deceleration = 0\n",
            "drives.quick_stop_deceleration[0]: must be positive, got 0.0",
        ),
        ("[drives]\nvendor_id = -1\n", "drives.vendor_id: must be an UNSIGNED32"),
        ("[joint_encoders]\nproduct_code = 1.5\n", "product_code: must be an integer"),
    ],
)
def test_bad_values_name_file_and_field(tmp_path, text: str, message: str | None):
    path = write(tmp_path, text)
    if message is None:
        assert load_hw_config(path).bus.bitrate == 1_000_000
        return
    with pytest.raises(HwConfigError) as info:
        load_hw_config(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)


def test_every_problem_is_reported_at_once(tmp_path):
    path = write(tmp_path, "[bus]\nperiod = -1\nbitrate = 0\n")
    with pytest.raises(HwConfigError, match=r"bus\.bitrate.*bus\.period"):
        load_hw_config(path)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(HwConfigError, match=r"nope\.toml: hardware config not found"):
        load_hw_config(tmp_path / "nope.toml")


def test_make_arm_kinds():
    assert isinstance(make_arm("sim", payload=0.5, seed=1), SimArm)
    arm = make_arm("can", DEFAULT_CONFIG, payload=0.5, seed=1)
    assert isinstance(arm, TwinCanArm)  # nobody else can be on the in-process virtual bus
    assert arm.twin.sim.payload == 0.5 and not arm.connected
    with pytest.raises(ValueError, match=r"--arm .mlp.: not sim, can, MODULE:FACTORY"):
        make_arm("mlp")
    with pytest.raises(ValueError, match="--config, --dry-run and --reset-faults are for --arm"):
        make_arm("sim", DEFAULT_CONFIG)
