"""TOML arm files: ArmConfig round trip, named errors for bad fields, every field in its
physical range, twins that cannot run refused, --arm-config."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import SimArm
from fcra_sim.config import (
    RANGES,
    VECTOR_FIELDS,
    ArmConfig,
    Range,
    add_arm_config_argument,
    arm_config_from_args,
)


def test_round_trip_keeps_every_field(tmp_path: Path):
    cfg = ArmConfig(
        n_segments=2, cable_ea=3.1e4, guide_friction=0.2, joint_encoder_bits=14, integrator="RK4"
    )
    path = cfg.to_toml(tmp_path / "arm.toml", "a comment\nover two lines")
    assert path.read_text().startswith("# a comment\n# over two lines\n[arm]\n")
    assert ArmConfig.from_toml(path) == cfg


def test_round_trip_carries_the_model_fields(tmp_path: Path):
    """The numbers the MJCF generator takes from the config travel through the arm file."""
    cfg = ArmConfig(
        slider_mass=0.07, payload_radius=0.04, disc_outer_radius=0.05, disc_thickness=0.004,
        base_disc_thickness=0.01, guide_hole_radius=0.003, tool_radius=0.009,
        base_frame_width=0.1, base_frame_thickness=0.012, base_frame_drop=0.05,
        slider_length=0.02, slider_width=0.01, motor_damping_ratio=0.8, constraint_steps=3,
        constraint_dmin=0.95, constraint_dmax=0.99, constraint_width=0.002,
    )  # fmt: skip
    assert ArmConfig.from_toml(cfg.to_toml(tmp_path / "arm.toml")) == cfg


def test_a_subset_keeps_the_other_defaults(tmp_path: Path):
    path = tmp_path / "arm.toml"
    path.write_text("[arm]\ncable_pretension = 150\n")  # an integer for a float field is fine
    cfg = ArmConfig.from_toml(path)
    assert cfg == ArmConfig(cable_pretension=150.0)
    assert ArmConfig.from_toml(path, payload=1.0).payload == 1.0


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "[arm]\ncable_stiffness = 1.0\n",
            r"arm\.toml \[arm\]: unknown fields \['cable_stiffness'\]",
        ),
        (
            "[arm]\ncable_ea = 'stiff'\n",
            r"arm\.toml \[arm\]: field 'cable_ea' must be a number, got 'stiff'",
        ),
        ("[arm]\nn_segments = 2.5\n", r"field 'n_segments' must be an integer, got 2\.5"),
        ("[arm]\njoint_encoder_bits = true\n", r"field 'joint_encoder_bits' must be an integer"),
        (
            "[arm]\ncable_ea = -5.0\n",
            r"arm\.toml \[arm\]: ArmConfig: cable_ea = -5\.0 is outside \(0, 1e\+06\] N",
        ),
        ("[arm]\npayload = 3.0\n", r"payload must be in \[0, 2\.5\] kg, got 3\.0"),
        (
            "[arm]\ndisc_outer_radius = 0.03\n",
            r"disc_outer_radius \(0\.03\) must exceed disc_radius",
        ),
        ("[arm]\nconstraint_dmax = 1.0\n", r"constraint_dmax = 1\.0 is outside \(0, 1\)"),
        ("[arm]\nconstraint_dmin = 0.9995\n", r"0 < dmin <= dmax < 1, got 0\.9995, 0\.999"),
        ("[arm]\nconstraint_steps = 0\n", r"constraint_steps = 0 is outside \[1, 1000\]"),
        ("[arm]\nintegrator = 4\n", r"field 'integrator' must be a string, got 4"),
        (
            "[arm]\nintegrator = 'euler'\n",
            r"integrator must be one of \('auto', 'Euler', 'implicitfast', 'implicit', "
            r"'RK4'\), got 'euler'",
        ),
        (
            "[arm]\ntimestep = 0.01\nintegrator = 'Euler'\n",
            r"timestep \(0\.01\) must be below 0\.005207 s with the Euler integrator",
        ),
        ("cable_ea = 1.0\n", r"arm\.toml: an arm file holds one \[arm\] table"),
        ("[arm]\ncable_ea = \n", r"arm\.toml: not valid TOML"),
    ],
)
def test_bad_fields_are_named(tmp_path: Path, text: str, match: str):
    path = tmp_path / "arm.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        ArmConfig.from_toml(path)


def test_missing_file_is_named(tmp_path: Path):
    with pytest.raises(ValueError, match=r"nothere\.toml: arm file not found"):
        ArmConfig.from_toml(tmp_path / "nothere.toml")


def test_arm_config_option(tmp_path: Path):
    parser = argparse.ArgumentParser()
    add_arm_config_argument(parser)
    assert arm_config_from_args(parser.parse_args([]), payload=0.5) == ArmConfig(payload=0.5)
    path = ArmConfig(cable_damping=55.0).to_toml(tmp_path / "arm.toml")
    args = parser.parse_args(["--arm-config", str(path)])
    assert arm_config_from_args(args).cable_damping == 55.0


TWIN_COMMANDS = (
    "demo", "run", "collect", "compare", "reproduce", "twin-report", "sim-can", "calibrate",
)  # fmt: skip
"""Every command that builds a twin."""


def test_every_twin_command_takes_an_arm_file():
    from fcra_sim.cli import build_parser

    subparsers = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    )
    lacking = [
        name
        for name in TWIN_COMMANDS
        if "--arm-config" not in subparsers.choices[name]._option_string_actions
    ]
    assert lacking == []


def test_euler_step_limit_is_where_the_drive_loop_turns_unstable():
    """Semi-implicit Euler on x'' = -omega^2 x - 2 zeta omega x' (damping explicit) has the
    update matrix [[1 - (h omega)^2, h (1 - 2 zeta h omega)], [-h omega^2, 1 - 2 zeta h omega]]
    on (x, v); its spectral radius crosses 1 at ArmConfig.euler_step_limit."""
    cfg = ArmConfig(motor_kp=0.05, motor_inertia=3e-6, motor_damping_ratio=0.6)
    omega, zeta = (cfg.motor_kp / cfg.motor_inertia) ** 0.5, cfg.motor_damping_ratio

    def radius(h: float) -> float:
        c = 1 - 2 * zeta * h * omega
        update = np.array([[1 - (h * omega) ** 2, h * c], [-h * omega**2, c]])
        return float(np.abs(np.linalg.eigvals(update)).max())

    assert radius(0.999 * cfg.euler_step_limit) < 1 < radius(1.001 * cfg.euler_step_limit)
    with pytest.raises(ValueError, match="must be below"):
        ArmConfig(timestep=0.02, integrator="Euler")
    # the default ("auto") runs Euler where it is stable and implicitfast beyond
    assert ArmConfig().mujoco_integrator == "Euler"
    assert ArmConfig(timestep=0.005).mujoco_integrator == "Euler"
    assert ArmConfig(timestep=0.01).mujoco_integrator == "implicitfast"
    assert ArmConfig(timestep=0.02, integrator="RK4").mujoco_integrator == "RK4"


NUMERIC_FIELDS = sorted(RANGES)


def _outside(bound: Range) -> st.SearchStrategy[float | int]:
    """Numbers outside ``bound``: NaN, the infinities, and values beyond either end (whole
    numbers for a count)."""
    if bound.integer:
        below = st.integers(-(2**62), int(bound.low) - 1)
        return st.one_of(below, st.integers(int(bound.high) + 1, 2**62))
    beyond = [st.just(bound.low) if bound.open_low else st.just(bound.low - 1)]
    beyond.append(st.just(bound.high) if bound.open_high else st.just(bound.high + 1))
    beyond.append(st.floats(bound.high, 1e30, exclude_min=not bound.open_high))
    beyond.append(st.floats(-1e30, bound.low, exclude_max=not bound.open_low))
    return st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), *beyond)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), name=st.sampled_from(NUMERIC_FIELDS))
def test_every_field_outside_its_range_is_refused_naming_file_field_and_value(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, name: str
):
    """An arm file is checked whole at load: a value outside a field's physical range (NaN
    and infinities included; TOML writes them `nan`, `inf`) is refused, the error naming the
    file, the field and the value (a vector field's values outside it)."""
    bound = RANGES[name]
    value = data.draw(_outside(bound))
    written: object = value
    if name in VECTOR_FIELDS and data.draw(st.booleans()):  # one bad value among good ones
        values = [float(x) for x in ArmConfig().per_channel(name)]
        values[data.draw(st.integers(0, len(values) - 1))] = value
        written = values
    path = tmp_path_factory.mktemp("arm") / "arm.toml"
    path.write_text(tomli_w.dumps({"arm": {name: written}}))
    with pytest.raises(ValueError) as refused:
        ArmConfig.from_toml(path)
    shown = [value] if isinstance(written, list) else value
    assert f"{path} [arm]: ArmConfig: {name} = {shown} is outside {bound}" in str(refused.value)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(NUMERIC_FIELDS), where=st.floats(0.0, 1.0))
def test_any_value_inside_a_fields_range_passes_its_own_check(name: str, where: float):
    """The ranges refuse only what lies outside them: a value inside one is not reported as
    outside (it may still break a rule between fields, e.g. payload above payload_max)."""
    bound = RANGES[name]
    value = bound.low + where * (bound.high - bound.low)
    if bound.integer:
        value = round(value)
    elif (value == bound.low and bound.open_low) or (value == bound.high and bound.open_high):
        value = (bound.low + bound.high) / 2
    try:
        ArmConfig(**{name: value})
    except ValueError as err:
        assert "is outside" not in str(err), err


def test_the_reported_cases_are_refused_at_load(tmp_path: Path):
    """``cable_ea = inf`` loaded and diverged on the first period; ``timestep = 1e-9``
    loaded and ended in a TypeError from mj_step."""
    for text, match in (
        ("cable_ea = inf", r"cable_ea = inf is outside \(0, 1e\+06\] N"),
        ("timestep = 1e-9", r"timestep = 1e-09 is outside \[1e-05, 0\.1\] s"),
        ("cable_damping = nan", r"cable_damping = nan is outside \[0, 1000\] N s/m"),
        ("drive_gain = [1, 1, 1, 1, 1, 1, 1, 1, -1]", r"drive_gain = \[-1\.0\] is outside"),
        ("latency_steps = 201", r"latency_steps \(201\) must be at most 10 control periods"),
        (
            "cable_pretension = 400\nmotor_max_torque = 0.1",
            r"cable_pretension \(400 N\) .* stalls a motor, .* = 314\.2 N",
        ),
    ):
        path = tmp_path / "arm.toml"
        path.write_text(f"[arm]\n{text}\n")
        with pytest.raises(ValueError, match=rf"arm\.toml \[arm\]: ArmConfig: {match}"):
            ArmConfig.from_toml(path)


def test_a_twin_that_cannot_integrate_is_refused_naming_the_field():
    """In range but too stiff or too damped for the step: the linearized step grows, and
    the error names the field whose default would make it run."""
    from fcra_sim.twin.sim_arm import GROWTH_LIMIT, integration_growth

    assert integration_growth(ArmConfig()) <= GROWTH_LIMIT
    for cfg, field in (
        (ArmConfig(cable_ea=9.0e5), "cable_ea = 900000.0 (default 25000.0)"),
        (ArmConfig(joint_damping=3.0), "joint_damping = 3.0 (default 0.05)"),
        (ArmConfig(timestep=0.02, latency_steps=0), "timestep = 0.02 (default 0.002)"),
    ):
        with pytest.raises(ValueError, match="the twin cannot run") as refused:
            SimArm(cfg)
        assert field in str(refused.value)


PHYSICS_FIELDS = sorted(set(RANGES) - {"n_segments", "timestep", "control_dt"})
"""Fields the run test below changes (not the step or period, which set its cost)."""


@st.composite
def _changed_fields(draw: st.DrawFn) -> dict[str, float | int]:
    """One to four physics fields away from their defaults, each inside its range: factors
    of up to 100 either way (whole numbers up to four times the default for counts)."""
    default = ArmConfig()
    names = draw(st.lists(st.sampled_from(PHYSICS_FIELDS), min_size=1, max_size=4, unique=True))
    changed: dict[str, float | int] = {}
    for name in names:
        bound, value = RANGES[name], getattr(default, name)
        if bound.integer:
            changed[name] = draw(st.integers(int(bound.low), 4 * max(int(value), 1)))
        elif value > 0:
            scaled = value * math.exp(draw(st.floats(-math.log(100), math.log(100))))
            changed[name] = min(max(scaled, bound.low if not bound.open_low else 1e-9), bound.high)
        else:
            changed[name] = draw(st.floats(bound.low, bound.low + 0.05 * (bound.high - bound.low)))
    return changed


@settings(max_examples=25, deadline=None)
@given(changed=_changed_fields(), seed=st.integers(0, 2**16))
def test_a_config_either_is_refused_naming_a_field_or_runs(
    changed: dict[str, float | int], seed: int
):
    """Whatever a config changes within the ranges, it is refused (the error naming a field
    it changed, or the twin's integration) or its twin runs bounded commands without
    diverging and stays inside its joint range."""
    try:
        cfg = ArmConfig(**changed)
    except ValueError as err:
        assert any(name in str(err) for name in changed), err
        return
    try:
        arm = SimArm(cfg, payload=0.0, seed=seed)
    except ValueError as err:
        assert "the twin cannot run" in str(err)
        return
    rng = np.random.default_rng(seed)
    with arm:
        for _ in range(15):
            arm.send_action(rng.uniform(-50.0, 50.0, cfg.n_motors))
        assert np.all(np.abs(arm.true_joint_angles()) < cfg.joint_range + 0.1)
