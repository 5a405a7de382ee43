"""Any arm as a source: ``--arm MODULE:FACTORY`` in make_arm, ``fcra collect`` and ``fcra run``,
and ``--arm-config`` on every command that runs the twin (``fcra tune-pid`` included)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import datasets
from fcra_sim.arm import Arm
from fcra_sim.cli import main
from fcra_sim.config import ArmConfig
from fcra_sim.hardware import ArmSourceError, make_arm, payload_known
from fcra_sim.identification.standin import StandInArm
from fcra_sim.twin.sim_arm import SimArm

TWIN = "fcra_sim.twin.sim_arm:SimArm"  # the twin's class is a factory(payload, seed) too
STANDIN = "fcra_sim.identification.standin:make"


def returns_a_config(payload: float, seed: int):
    """A factory that returns what is not an Arm."""
    return ArmConfig()


def returns_connected(payload: float, seed: int) -> Arm:
    arm = SimArm(payload=payload, seed=seed)
    arm.connect()
    return arm


def takes_no_seed(payload: float) -> Arm:
    return SimArm(payload=payload)


NOT_CALLABLE = 3


def drive(arm: Arm, steps: int = 25) -> np.ndarray:
    """[steps, 2n] joint readings under a fixed motor-velocity pattern (rad/s)."""
    u = np.tile([6.0, -3.0, -3.0], arm.n_motors // 3)
    with arm:
        out = []
        for _ in range(steps):
            arm.send_action(u)
            out.append(arm.get_observation().joint_angles)
    return np.array(out)


@settings(max_examples=4, deadline=None)
@given(payload=st.sampled_from([0.0, 0.7, 2.5]), seed=st.integers(0, 3))
def test_a_factory_arm_is_the_arm_the_factory_makes(payload, seed):
    arm = make_arm(TWIN, payload=payload, seed=seed)
    assert isinstance(arm, SimArm) and not arm.connected
    assert arm.simulation().payload == payload
    np.testing.assert_array_equal(drive(arm), drive(SimArm(payload=payload, seed=seed)))
    assert payload_known(TWIN) and payload_known("sim")


def test_the_standin_through_its_factory_sags_more_under_a_payload():
    light, heavy = (drive(make_arm(STANDIN, payload=p, seed=0), 60) for p in (0.0, 2.5))
    assert isinstance(make_arm(STANDIN), StandInArm)
    assert np.abs(heavy - light).max() > np.deg2rad(0.5)  # the payload reaches its physics


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_such_package.arm:make", "no module named 'no_such_package' (not installed"),
        ("fcra_sim.twin.sim_arm:NoSuchArm", "'fcra_sim.twin.sim_arm' has no attribute 'NoSuchArm'"),
        ("test_arm_sources:NOT_CALLABLE", "'NOT_CALLABLE' is a int, not a callable factory"),
        ("test_arm_sources:returns_a_config", "returned a ArmConfig, not an fcra_sim.Arm"),
        ("test_arm_sources:returns_connected", "the factory returned a connected arm"),
        ("test_arm_sources:takes_no_seed", "signature does not take factory(payload: float"),
        ("a:b:c", "expected MODULE:FACTORY, e.g. mylab.arm:make (one colon)"),
        (":make", "expected MODULE:FACTORY"),
        ("mlp", "not sim, can, MODULE:FACTORY or an installed arm"),
    ],
)  # fmt: skip
def test_a_bad_factory_is_named_with_the_reason(spec, message):
    with pytest.raises(ArmSourceError) as info:
        make_arm(spec)
    assert str(info.value).startswith(f"--arm {spec!r}: ") and message in str(info.value)


def test_options_of_other_arms_are_refused():
    with pytest.raises(ValueError, match="--arm-config is the twin's"):
        make_arm(TWIN, cfg=ArmConfig())
    with pytest.raises(
        ValueError, match="--config, --dry-run and --reset-faults are for --arm can"
    ):
        make_arm(TWIN, dry_run=True)


def test_collect_from_a_factory_arm_one_dataset_per_payload(tmp_path, capsys):
    out = tmp_path / "rec"
    argv = ["collect", "--arm", STANDIN, "--payloads", "0", "2", "--samples", "150",
            "--quiet", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    light, heavy = datasets.load(out / "load_0.00kg.npz"), datasets.load(out / "load_2.00kg.npz")
    assert (light.payload, heavy.payload) == (0.0, 2.0)
    assert light.meta["source"] == STANDIN and light.n_samples == 150
    np.testing.assert_array_equal(light.u.shape, (150, 9))
    # the stand-in's encoder offsets show at rest, before the first command acts
    assert np.abs(light.y[0]).max() > np.deg2rad(0.05)
    before = (out / "load_0.00kg.npz").read_bytes()
    assert main(argv) == 1  # a second run replaces nothing
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert (out / "load_0.00kg.npz").read_bytes() == before
    assert main(["collect", "--arm", "nope:make", "--payloads", "0", "--out", str(out)]) == 1


def test_tune_pid_takes_the_arm_config_and_run_takes_a_factory_arm(tmp_path, capsys):
    """tune-pid on recordings of another arm: --arm-config is the twin it tunes on (without it,
    an error); fcra run then drives the factory's arm with the gains, and with a DDMPC built on
    its recordings."""
    rec = tmp_path / "rec"
    assert main(["collect", "--arm", STANDIN, "--payloads", "1", "--samples", "2500",
                 "--quiet", "--out", str(rec)]) == 0  # fmt: skip
    gains = tmp_path / "pid.json"
    tune = ["tune-pid", "--data", str(rec), "--evaluations", "2", "--margin", "1", "--jobs", "1",
            "--out", str(gains)]  # fmt: skip
    assert main(tune) == 2
    err = capsys.readouterr().err
    assert err.startswith("fcra tune-pid: error: ")
    assert "record no twin (meta arm_config): pass --arm-config FILE" in err
    scores = {}
    for name, cfg in (
        ("default", ArmConfig()),
        ("stiff", ArmConfig(motor_kp=3 * ArmConfig().motor_kp)),
    ):
        path = cfg.to_toml(tmp_path / f"{name}.toml")
        assert main([*tune, "--arm-config", str(path)]) == 0
        history = json.loads(gains.with_suffix(".history.json").read_text())
        scores[name] = [h["mae_deg"] for h in history]
    assert len(scores["default"]) == 2
    assert scores["default"] != scores["stiff"]  # the same candidates, scored on another twin
    out = tmp_path / "run"
    assert main(["run", "--arm", STANDIN, "--controller", "pid", "--pid-gains", str(gains),
                 "--task", "five", "--payload", "1", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["arm"] == STANDIN and report["payload_kg"] == 1.0
    assert 0.0 < report["metrics"]["mae_deg"] < 3.0
    # DDMPC on the stand-in's own recordings (they record no twin: the default geometry)
    assert main(["run", "--arm", STANDIN, "--controller", "ddmpc", "--data", str(rec),
                 "--task", "five", "--payload", "1", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["selected_load_kg"] == 1.0 and report["metrics"]["failed_solves"] == 0
    assert report["metrics"]["mae_deg"] < 1.0
    assert main(["run", "--arm", STANDIN, "--controller", "pid", "--pid-gains", str(gains),
                 "--arm-config", str(tmp_path / "default.toml")]) == 2  # fmt: skip
    assert "--arm-config is the twin's" in capsys.readouterr().err


TWIN_COMMANDS = ("collect", "run", "tune-pid", "twin-report", "transfer", "calibrate",
                 "reproduce", "compare", "demo", "sim-can", "view")  # fmt: skip


def test_every_command_that_runs_the_twin_takes_an_arm_file():
    from fcra_sim.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices
    lacking = [name for name in TWIN_COMMANDS
               if "--arm-config" not in commands[name]._option_string_actions]  # fmt: skip
    assert lacking == []


def test_tuning_tries_gentler_gains_when_the_whole_grid_fails(monkeypatch):
    """An arm whose delay makes every point of the coarse grid ring (here: a grid of one
    unstable point, kp 200 /s at 50 Hz) is tuned on the gentle grid instead of failing."""
    from fcra_sim.datasets.collection import collect_dataset
    from fcra_sim.datasets.excitation import make_excitation
    from fcra_sim.experiments import pid_tuning

    with SimArm(payload=1.0, seed=2) as arm:
        meta = {"arm_config": arm.cfg.to_dict()}
        rng = np.random.default_rng(2)
        ds = collect_dataset(arm, make_excitation("prbs"), 2500, payload=1.0, rng=rng, meta=meta)
    monkeypatch.setattr(pid_tuning, "GRID", ((200.0, 0.5, 0.01),))
    with pytest.raises(pid_tuning.TuningError):
        pid_tuning.tune_pid(ds, max_evaluations=1, margin=1.0)
    result = pid_tuning.tune_pid(ds, max_evaluations=1 + len(pid_tuning.GENTLE_GRID), margin=1.0)
    g = result.gains
    chosen = [float(np.mean(g.kp)), float(np.mean(g.ki / g.kp)), float(np.mean(g.kd))]
    assert any(np.allclose(chosen, point) for point in pid_tuning.GENTLE_GRID)
    assert result.score_deg < 2.0  # a working PID on the twin, deg
