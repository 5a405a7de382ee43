"""The MJCF generator: checked-in files, masses, keyframe, classes, and numbers from ArmConfig."""

from __future__ import annotations

import ast
import re
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from fcra_sim import ArmConfig, build_model
from fcra_sim.twin import model as model_module
from fcra_sim.twin.model import (
    default_model_path,
    default_scene_path,
    link_inertia,
    motor_kv,
    payload_inertia,
    scene_xml,
    to_xml,
)

COMPILED = (
    "body_mass", "body_inertia", "body_pos", "body_ipos", "geom_size", "geom_pos", "geom_quat",
    "geom_matid", "site_pos", "site_size", "jnt_range", "jnt_solref", "jnt_solimp",
    "dof_damping", "dof_armature", "dof_frictionloss", "tendon_stiffness",
    "tendon_lengthspring", "tendon_damping", "actuator_gear", "actuator_gainprm",
    "actuator_biasprm", "actuator_forcerange", "actuator_actrange", "key_qpos", "cam_pos",
)  # fmt: skip


@pytest.mark.parametrize("n", [2, 4])
def test_checked_in_scene_compiles_to_the_built_model(n: int):
    cfg = ArmConfig(n_segments=n)
    path = default_scene_path(n)
    assert path.read_text() == scene_xml(cfg), f"{path} is stale: run write_default_models()"
    shipped, built = mujoco.MjModel.from_xml_path(str(path)), build_model(cfg)
    assert (shipped.nlight, shipped.ncam, shipped.ntex) == (built.nlight, built.ncam, 1)
    for field in COMPILED:
        assert np.array_equal(getattr(shipped, field), getattr(built, field)), field


def test_total_mass_is_the_config_masses():
    cfg = ArmConfig(payload=1.5, link_mass=0.25, slider_mass=0.07)
    model = build_model(cfg)
    expected = cfg.n_segments * cfg.link_mass + cfg.n_motors * cfg.slider_mass + cfg.payload
    assert model.body_mass.sum() == pytest.approx(expected, rel=1e-9)
    assert model.body_mass[model.body("slider0").id] == pytest.approx(cfg.slider_mass)
    seg = model.body("seg1").id
    np.testing.assert_allclose(model.body_inertia[seg], link_inertia(cfg), rtol=1e-5)
    payload = model.body("payload").id
    np.testing.assert_allclose(
        model.body_inertia[payload], 2 / 5 * cfg.payload * cfg.payload_radius**2, rtol=1e-5
    )


def test_home_keyframe_is_the_zero_pose():
    cfg = ArmConfig()
    model = build_model(cfg)
    home = model.key("home")
    assert not home.qpos.any() and not home.qvel.any() and not home.act.any()
    assert np.array_equal(home.qpos, model.qpos0)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, home.id)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site("ee").xpos, [cfg.reach, 0.0, 0.0], atol=1e-12)


def test_every_default_class_and_material_is_used():
    root = ET.fromstring(to_xml(ArmConfig(n_segments=2)))
    defaults = root.find("default")
    assert defaults is not None
    classes = {d.get("class") for d in defaults.iter("default")} - {None}
    used = {e.get("class") for e in root.iter() if e.tag != "default"} - {None}
    assert classes == used
    model = build_model(ArmConfig(n_segments=2))
    materials = set(model.geom_matid) | set(model.site_matid) | set(model.tendon_matid)
    assert materials - {-1} == set(range(model.nmat))


def test_drawn_sizes_follow_the_config():
    """The payload is drawn at its physical radius; discs, tool and sliders at theirs."""
    cfg = ArmConfig(
        payload_radius=0.04, disc_outer_radius=0.05, disc_thickness=0.004, tool_radius=0.009,
        slider_length=0.02, slider_width=0.01, guide_hole_radius=0.003,
    )  # fmt: skip
    model = build_model(cfg)
    sphere = model.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE
    assert model.geom_size[sphere, 0].tolist() == [cfg.payload_radius]
    discs = model.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert np.all(model.geom_size[discs, 0] == cfg.disc_outer_radius)
    assert model.geom("tool").size[0] == cfg.tool_radius
    slider = model.geom_bodyid == model.body("slider0").id
    half = np.array([cfg.slider_length, cfg.slider_width, cfg.slider_width]) / 2
    np.testing.assert_allclose(model.geom_size[slider][0], half)
    assert model.site("hole_p0_0").size[0] == cfg.guide_hole_radius


def test_constraint_and_drive_fields_reach_the_model():
    cfg = ArmConfig(
        constraint_steps=3, constraint_dmin=0.95, constraint_dmax=0.99, constraint_width=0.002,
        motor_damping_ratio=0.9,
    )  # fmt: skip
    model = build_model(cfg)
    hinge = model.joint("j1b").id
    np.testing.assert_allclose(model.jnt_solref[hinge], [3 * cfg.timestep, 1.0])
    np.testing.assert_allclose(model.jnt_solimp[hinge, :3], [0.95, 0.99, 0.002])
    np.testing.assert_allclose(
        model.dof_solref[model.joint("j0a").dofadr[0]], [3 * cfg.timestep, 1.0]
    )
    np.testing.assert_allclose(model.jnt_solimp[model.joint("s2").id, :3], [0.95, 0.99, 0.002])
    kv = 2 * cfg.motor_damping_ratio * np.sqrt(cfg.motor_kp * cfg.motor_inertia)
    assert motor_kv(cfg) == pytest.approx(kv)
    assert model.actuator("v0").gainprm[0] == pytest.approx(kv, rel=1e-5)


def test_payload_inertia_is_a_solid_sphere():
    np.testing.assert_allclose(payload_inertia(2.0, 0.05), np.full(3, 0.4 * 2.0 * 0.05**2))


def test_model_module_has_no_numbers_of_its_own():
    """Every physical number of the model comes from ArmConfig; colours and the scene live in
    arm.xml and scene.xml. model.py may hold 0, 1 and 2 as floats (the arithmetic of
    formulas: a zero coordinate, unit damping ratio, doubling and halving) and integers
    (counts, indices and the exact ratios of inertia formulas); any other float literal, or
    a decimal number inside a string, would be a parameter outside the config."""
    tree = ast.parse(open(model_module.__file__).read())
    docstrings = {  # of the module, functions and constants: statements of a lone string
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
    }
    floats, decimals = [], []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Constant) or id(node) in docstrings:
            continue
        if isinstance(node.value, float) and node.value not in (0.0, 1.0, 2.0):
            floats.append((node.lineno, node.value))
        if isinstance(node.value, str) and re.search(r"\d\.\d|\d+e-?\d", node.value):
            decimals.append((node.lineno, node.value))
    assert floats == [] and decimals == []


def test_default_model_path_is_the_repository_models_folder():
    assert default_model_path(3).is_file() and default_scene_path(3).is_file()
