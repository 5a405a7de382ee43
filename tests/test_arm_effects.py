"""What real arms have and the twin models: per-motor drive gains, a command delay of up to
several control periods, motor backlash and joint-encoder offsets; the defaults are the twin
as it was, bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import Arm, ArmConfig, Observation, SimArm
from fcra_sim.datasets import Dataset, load, save
from fcra_sim.twin.kernels import drive_command
from fcra_sim.twin.model import model_fingerprint, motor_joint_map

ROLLOUTS = Path(__file__).with_name("data") / "twin_rollouts_fc55fd9.npz"
"""Seeded rollouts of :func:`rollout` recorded with the twin of commit fc55fd9, before these
effects: per period the measured joint angles, measured motor angles and true joint angles."""

ROLLOUT_CASES = {
    "default": (ArmConfig(), 1.0),
    "latency_12ms": (ArmConfig(latency_steps=6), 2.5),
    "ideal_2seg": (ArmConfig.ideal(n_segments=2, joint_friction=0.05), 0.0),
}
"""The configs of :data:`ROLLOUTS` (``ideal_2seg`` was recorded with the pin friction on)."""

EXPLICIT_DEFAULTS = {
    "drive_gain": (1.0,) * 9,
    "motor_backlash": (0.0,) * 9,
    "joint_encoder_offset": (0.0,) * 6,
}


def rollout(cfg: ArmConfig, payload: float, periods: int = 80, seed: int = 5) -> np.ndarray:
    """[periods, 2n + 3n + 2n] measured joints, measured motors and true joints under
    seeded tension-neutral joint moves with motor noise on top."""
    rng = np.random.default_rng(seed)
    joint_to_motor = motor_joint_map(cfg)
    rates = rng.uniform(-0.4, 0.4, size=(periods // 10, cfg.n_joints)).repeat(10, axis=0)
    rows = []
    with SimArm(cfg, payload=payload, seed=seed) as arm:
        for rate in rates:
            obs = arm.get_observation()
            rows.append(np.r_[obs.joint_angles, obs.motor_angles, arm.true_joint_angles()])
            arm.send_action(joint_to_motor @ rate + rng.normal(0.0, 2.0, cfg.n_motors))
    return np.array(rows)


@pytest.mark.parametrize("name", sorted(ROLLOUT_CASES))
def test_defaults_replay_the_twin_before_the_effects_bit_for_bit(name: str):
    cfg, payload = ROLLOUT_CASES[name]
    recorded = np.load(ROLLOUTS)[name]
    assert np.array_equal(rollout(cfg, payload), recorded)
    if cfg.n_segments == 3:  # the same with every new field written out at its default
        explicit = cfg.replace(**EXPLICIT_DEFAULTS)
        assert explicit == cfg
        assert np.array_equal(rollout(explicit, payload), recorded)


def test_the_default_model_fingerprint_is_unchanged():
    """The MJCF of the defaults, as datasets record it (fc55fd9's values)."""
    assert model_fingerprint(ArmConfig()) == "0b0c57f82306ced4"
    assert model_fingerprint(ArmConfig(n_segments=2)) == "bc194d2b233acbcc"
    effects = ArmConfig(
        drive_gain=1.1, motor_backlash=0.004, joint_encoder_offset=0.01, latency_steps=13
    )
    assert model_fingerprint(effects) == model_fingerprint(ArmConfig())  # none is in the MJCF


def _motions(cfg: ArmConfig, commands: np.ndarray, seed: int = 0) -> np.ndarray:
    """[T + 1, 2n + 3n + 3n] measured joints and motors, and true motor angles, under
    ``commands`` [T, 3n] from the settled home pose at 0.5 kg."""
    rows = []
    with SimArm(cfg, payload=0.5, seed=seed) as arm:
        for u in [*commands, None]:
            obs = arm.get_observation()
            rows.append(np.r_[obs.joint_angles, obs.motor_angles, arm.true_motor_angles()])
            if u is not None:
                arm.send_action(u)
    return np.array(rows)


def _pulses(n: int, seed: int) -> np.ndarray:
    """[n, 9] tension-neutral joint moves, a few periods each, rad/s of motor."""
    rng = np.random.default_rng(seed)
    rates = rng.uniform(-0.5, 0.5, size=(n // 4 + 1, 6)).repeat(4, axis=0)[:n]
    return rates @ motor_joint_map(ArmConfig()).T


@settings(max_examples=6, deadline=None)
@given(periods=st.integers(1, 2), steps=st.integers(0, 9))
def test_a_delay_of_whole_periods_is_the_command_sent_that_much_later(periods: int, steps: int):
    """A delay of q periods and r steps runs exactly as r steps with the commands sent q
    periods later (zeros before): the drives see the same sequence."""
    cfg = ArmConfig(latency_steps=periods * 10 + steps)
    commands = _pulses(12, seed=steps)
    later = np.r_[np.zeros((periods, 9)), commands]
    delayed = _motions(cfg, commands)
    shifted = _motions(cfg.replace(latency_steps=steps), later)
    assert np.array_equal(delayed[:, 6:], shifted[: len(delayed), 6:])  # the motors
    assert not np.any(delayed[1 : periods + 1, 6:15])  # nothing moves before it arrives


def test_the_delay_runs_the_previous_command_for_the_first_steps_of_a_period():
    """Within a period the motion of a new command starts ``r`` steps late: one period of
    +u moves a motor about (S - r) / S as far as without delay, the rest comes next period."""
    u = np.zeros(9)
    u[0] = 50.0
    moved = {}
    for steps in (0, 4):
        cfg = ArmConfig.ideal(latency_steps=steps)
        moved[steps] = _motions(cfg, np.array([u, np.zeros(9)]))[:, 6 + 9]
    assert moved[4][1] == pytest.approx(0.6 * moved[0][1], rel=0.15)
    assert moved[4][2] == pytest.approx(moved[0][2], rel=0.05)


def test_drive_gains_scale_what_the_motors_turn():
    """A drive gain g turns a motor at g u: the twin with gains under u is the twin without
    them under g u, and its encoders measure g u dt per period."""
    gain = np.linspace(0.9, 1.1, 9)
    cfg = ArmConfig.ideal(drive_gain=tuple(gain))
    commands = _pulses(20, seed=1)
    assert np.array_equal(_motions(cfg, commands), _motions(ArmConfig.ideal(), commands * gain))
    rate = np.deg2rad([8.0, -5.0, 4.0, 6.0, -7.0, 3.0])  # joint rates, rad/s
    steady = np.tile(motor_joint_map(cfg) @ rate, (50, 1))
    travel = _motions(cfg, steady)[-1, 6:15]
    # a velocity drive integrates its command (small servo lag)
    np.testing.assert_allclose(travel, gain * steady.sum(axis=0) * cfg.control_dt, rtol=0.03,
                               atol=0.1)  # fmt: skip


@settings(max_examples=5, deadline=None)
@given(offsets=st.lists(st.floats(-0.01, 0.01), min_size=6, max_size=6))
def test_joint_encoder_offsets_add_to_every_joint_reading(offsets: list[float]):
    """The measured joint angles are the true ones plus the offsets (no noise or
    quantization here); the physics and the motor readings do not change."""
    cfg = ArmConfig.ideal(joint_encoder_offset=tuple(offsets))
    commands = _pulses(8, seed=2)
    offset, plain = _motions(cfg, commands), _motions(ArmConfig.ideal(), commands)
    np.testing.assert_allclose(offset[:, :6] - plain[:, :6], np.tile(offsets, (9, 1)), atol=1e-15)
    assert np.array_equal(offset[:, 6:], plain[:, 6:])


def test_offset_noise_and_quantization_come_in_that_order():
    """Offset, then noise, then quantization: every reading lies on the encoder's grid and
    averages to true + offset."""
    bits, offset = 14, np.deg2rad(0.3)
    cfg = ArmConfig(joint_encoder_bits=bits, joint_encoder_offset=offset)
    lsb = 2 * np.pi / 2**bits
    with SimArm(cfg, seed=4) as arm:
        readings = np.array([arm.get_observation().joint_angles for _ in range(400)])
        true = arm.true_joint_angles()
    np.testing.assert_allclose(readings / lsb, np.rint(readings / lsb), atol=1e-9)
    np.testing.assert_allclose(readings.mean(axis=0), true + offset, atol=lsb)
    assert readings.std(axis=0).mean() == pytest.approx(cfg.joint_encoder_noise, rel=0.25)


def test_backlash_is_play_between_the_motor_and_its_slider():
    """A motor reversing turns through its play before its slider follows: its encoder sees
    the whole motion, the slider (and through the cables the joints) lag by the play."""
    play = 0.02  # rad of motor angle, large enough to see against the drive's lag
    u = np.zeros((30, 9))
    u[:10, 0], u[10:, 0] = 20.0, -20.0  # 4 rad forward, then 8 rad back
    cfg = ArmConfig.ideal(motor_backlash=play)
    gear = cfg.screw_gear
    with SimArm(cfg, seed=0) as loose, SimArm(ArmConfig.ideal(), seed=0) as tight:
        home = loose.slider_positions()[0]
        lag = []
        for command in u:
            loose.send_action(command)
            tight.send_action(command)
            lag.append((tight.slider_positions()[0] - loose.slider_positions()[0]) * gear)
            # the shaft is where the slider is plus its place in the play, never farther
            slider = (loose.slider_positions()[0] - home) * gear
            assert abs(loose.true_motor_angles()[0] - slider) <= play / 2 + 1e-9
        motor_loose = loose.get_observation().motor_angles[0]
        motor_tight = tight.get_observation().motor_angles[0]
    assert lag[9] == pytest.approx(play / 2, rel=0.1)  # forward: behind by half the play
    assert lag[-1] == pytest.approx(-play / 2, rel=0.1)  # back: the other flank
    assert motor_loose == pytest.approx(motor_tight, abs=2e-3)  # the encoder sees it all


def test_latency_in_seconds_still_loads(tmp_path: Path):
    """Arm files and datasets written before latency_steps carry latency in seconds: it
    becomes the steps the twin always rounded it to."""
    old = tmp_path / "old.toml"
    old.write_text("[arm]\nlatency = 0.004\ncable_ea = 30000.0\n")
    assert ArmConfig.from_toml(old) == ArmConfig(cable_ea=3.0e4)
    meta = {**ArmConfig().to_dict(), "timestep": 0.0025, "latency": 0.005}
    del meta["latency_steps"]
    assert ArmConfig.from_dict(meta).latency_steps == 2  # 2.5 steps rounded, as before
    long = tmp_path / "long.toml"
    long.write_text("[arm]\nlatency = 0.046\n")  # beyond one period: now it can be
    assert ArmConfig.from_toml(long).latency_steps == 23
    clash = tmp_path / "clash.toml"
    clash.write_text("[arm]\nlatency = 0.004\nlatency_steps = 3\n")
    with pytest.raises(ValueError, match=r"clash\.toml \[arm\]: latency = 0\.004 s is 2 steps"):
        ArmConfig.from_toml(clash)


def test_vector_fields_round_trip_and_broadcast(tmp_path: Path):
    gains = tuple(np.round(np.linspace(0.9, 1.1, 9), 3))
    cfg = ArmConfig(drive_gain=gains, joint_encoder_offset=0.005, motor_backlash=0.003)
    path = cfg.to_toml(tmp_path / "arm.toml")
    assert "drive_gain = [" in path.read_text()
    again = ArmConfig.from_toml(path)
    assert again == cfg and again.drive_gain == gains
    np.testing.assert_array_equal(again.per_channel("joint_encoder_offset"), np.full(6, 0.005))
    assert ArmConfig(drive_gain=[1.05] * 9) == ArmConfig(drive_gain=1.05)  # the same arm
    assert ArmConfig(n_segments=2, joint_encoder_offset=0.01).per_channel(
        "joint_encoder_offset"
    ).shape == (4,)
    path.write_text("[arm]\ndrive_gain = [1.0, 1.1]\n")
    with pytest.raises(ValueError, match=r"arm\.toml \[arm\]: .*drive_gain must hold one value "
                       r"per motor \(9 for n_segments = 3\) or one for all, got 2"):  # fmt: skip
        ArmConfig.from_toml(path)


def test_datasets_written_before_the_effects_load_as_the_same_twin(tmp_path: Path):
    """A dataset's metadata from before these fields (``latency`` in seconds, no gains,
    offsets or backlash) gives the default twin, and one with them keeps its vectors."""
    old = ArmConfig().to_dict()
    for name in ("latency_steps", *EXPLICIT_DEFAULTS):
        del old[name]
    old["latency"] = 0.004
    n = 20
    ds = Dataset(
        u=np.zeros((n, 9)), y=np.zeros((n, 6)), motor_angles=np.zeros((n, 9)),
        time=np.arange(n) * 0.02, payload=0.0, dt=0.02, meta={"arm_config": old},
    )  # fmt: skip
    assert load(save(ds, tmp_path / "old.npz")).arm_config == ArmConfig()
    fitted = ArmConfig(drive_gain=tuple(np.linspace(0.95, 1.05, 9)), latency_steps=13)
    ds.meta["arm_config"] = fitted.to_dict()
    assert load(save(ds, tmp_path / "new.npz")).arm_config == fitted


class _EffectsOutside(Arm):
    """The same effects written outside the twin on the public Arm interface, as a user's
    arm would have them: a queue of whole periods of delay, the drive gain and the play on
    the command, offsets and the shaft's play on the readings, around a plain SimArm."""

    def __init__(self, cfg: ArmConfig, payload: float):
        super().__init__(cfg.control_dt, cfg.n_motors, cfg.n_joints, cfg.motor_max_velocity)
        inner_delay = cfg.latency_steps % cfg.substeps
        plain = cfg.replace(
            drive_gain=1.0, motor_backlash=0.0, joint_encoder_offset=0.0,
            latency_steps=inner_delay,
        )  # fmt: skip
        self.inner = SimArm(plain, payload=payload, seed=0)
        self.inner.u_max = 10 * cfg.motor_max_velocity  # the gains may exceed the clip
        self.cfg = cfg
        self.queue = [np.zeros(9)] * (cfg.latency_steps // cfg.substeps)
        self.play = np.zeros(9)

    def _connect(self) -> None:
        self.inner.connect()

    def _disconnect(self) -> None:
        self.inner.disconnect()

    def _read(self) -> Observation:
        obs = self.inner.get_observation()
        return Observation(
            time=obs.time,
            motor_angles=obs.motor_angles + self.play,
            joint_angles=obs.joint_angles + self.cfg.per_channel("joint_encoder_offset"),
        )

    def _write(self, u: np.ndarray) -> None:
        self.queue.append(u.copy())
        shaft = self.cfg.per_channel("drive_gain") * self.queue.pop(0) * self.dt
        half = self.cfg.per_channel("motor_backlash") / 2
        moved = np.minimum(np.maximum(self.play + shaft, -half), half)
        screw = shaft - (moved - self.play)
        self.play = moved
        self.inner.send_action(screw / self.dt)


def test_an_arm_file_replays_an_arm_with_these_effects_measured_angles_included(
    tmp_path: Path,
):
    """``SimArm(ArmConfig.from_toml(FILE))`` records what an arm with the file's gains, delay,
    backlash and offsets built outside the twin records: measured joint and motor angles."""
    cfg = ArmConfig(
        drive_gain=tuple(np.linspace(0.9, 1.1, 9)),
        latency_steps=13,
        motor_backlash=tuple(np.linspace(0.002, 0.01, 9)),
        joint_encoder_offset=tuple(np.deg2rad(np.linspace(-0.3, 0.3, 6))),
        joint_encoder_noise=0.0,
        joint_encoder_bits=0,
        motor_encoder_counts=0,
    )
    twin = ArmConfig.from_toml(cfg.to_toml(tmp_path / "arm.toml"))
    commands = _pulses(60, seed=3) + np.random.default_rng(3).normal(0.0, 3.0, (60, 9))
    recorded, replayed = [], []
    for arm, rows in ((_EffectsOutside(cfg, 1.0), recorded), (SimArm(twin, 1.0, 0), replayed)):
        with arm:
            for u in commands:
                obs = arm.get_observation()
                rows.append(np.r_[obs.joint_angles, obs.motor_angles])
                arm.send_action(u)
    assert np.array_equal(np.array(replayed), np.array(recorded))
    assert np.ptp(np.array(recorded)[:, :6], axis=0).min() > np.deg2rad(1.0)  # it moved


@settings(max_examples=60, deadline=None)
@given(
    travel=st.lists(st.floats(-0.05, 0.05, allow_subnormal=False), min_size=1, max_size=30),
    backlash=st.floats(0.0, 0.02),
    gain=st.floats(0.5, 2.0),
)
def test_the_play_operator_keeps_the_shaft_within_its_play(
    travel: list[float], backlash: float, gain: float
):
    """drive_command: the shaft turns gain u dt; the slider follows with what the play does
    not take, so shaft = slider + play with |play| <= backlash / 2, and the slider moves only
    while the shaft presses a flank (then by the shaft's whole travel)."""
    dt = 0.02
    play, slider, shaft = np.zeros(1), 0.0, 0.0
    out = np.zeros(1)
    for step in travel:
        before = play[0]
        drive_command(np.array([step / dt]), np.array([gain]), np.array([backlash]), play, dt, out)
        moved, turned = out[0] * dt, gain * step
        slider, shaft = slider + moved, shaft + turned
        assert abs(play[0]) <= backlash / 2 + 1e-15
        assert shaft == pytest.approx(slider + play[0], abs=1e-12)
        if abs(moved) > 1e-12:  # pressing a flank: on it after, and moving the way the shaft turned
            assert abs(play[0]) == pytest.approx(backlash / 2, abs=1e-12)
            assert np.sign(moved) == np.sign(turned)
        else:
            assert abs(before + turned) <= backlash / 2 + 1e-12


def test_a_stop_drops_the_commands_on_their_way():
    """Stopping the drives stops them now; a command sent before the stop never arrives."""
    cfg = ArmConfig.ideal(latency_steps=25)  # two and a half periods
    with SimArm(cfg, seed=0) as arm:
        arm.send_action(np.full(9, 20.0))
        arm.stop()
        before = arm.true_motor_angles()
        for _ in range(4):
            arm.send_action(np.zeros(9))
        np.testing.assert_allclose(arm.true_motor_angles(), before, atol=1e-3)


def test_a_command_on_its_way_is_what_was_sent_whatever_the_caller_does_after():
    """The array send_action returns is the caller's: writing into it does not change the
    command still waiting a period for the drives."""
    cfg = ArmConfig.ideal(latency_steps=12)
    moved = []
    for scribble in (False, True):
        with SimArm(cfg, seed=0) as arm:
            sent = arm.send_action(np.full(9, 20.0))
            if scribble:
                sent[:] = -200.0
            arm.send_action(np.zeros(9))
            arm.send_action(np.zeros(9))
            moved.append(arm.true_motor_angles())
    assert np.array_equal(moved[0], moved[1]) and moved[0].min() > 0.2
