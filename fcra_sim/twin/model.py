"""MJCF of the cable-driven arm, generated from an :class:`ArmConfig`.

Files, in the layout of MuJoCo Menagerie's models:

* ``arm.xml`` (next to this module): the arm's fixed part -- compiler and solver choices,
  the default classes (``hinge``, ``slider``, ``link``, ``disc``, ``guide``, ``cable``,
  ``drive``) and the named materials. :func:`to_xml` fills every number of the classes and
  options from the config and adds the bodies, cables, drives and the ``home`` keyframe (the
  straight pose with the sliders at home), so each element states only what is its own.
* ``scene.xml``: what surrounds the arm (offscreen size, sky, light, the ``side`` camera); it
  includes the arm file. :func:`build_model` compiles the scene around :func:`to_xml`'s arm;
  ``models/fcra{n}.xml`` and ``models/scene{n}.xml`` are the checked-in pair.

Every physical number comes from :class:`ArmConfig`; colours and the scene are the only other
numbers, and they live in the two XML files. Numbers are written with six significant digits
(the cables' rest lengths with nine decimals), so the checked-in files compile to the model
:func:`build_model` returns. The model is built as an XML tree rather than with ``MjSpec``:
``MjSpec.to_xml`` writes the compiled values (radians, quaternions) at six digits, so the file
it writes would not compile back to the same model.

Structure (base frame: x along the straight arm, z up):

* ``seg{k}`` (k = 0..n-1): one link per universal joint. Its frame sits on joint k's centre;
  two perpendicular hinges ``j{k}a`` (about z, beta_2k) and ``j{k}b`` (about y, beta_2k+1) make
  the universal joint. A guide disc ``disc_offset`` past the joint and one ``disc_offset``
  before the next joint carry the guide holes; the last link carries the end-effector site
  ``ee`` and the ``payload`` body, whose mass is changed at run time.
* ``slider{i}`` (i = 0..3n-1): the leadscrew slider of motor i, a slide joint ``s{i}`` behind
  the base disc. Its axis points away from the arm, so a positive motor angle pulls the cable.
  The rotor and screw inertia appear as the slider's armature, ``inertia (2 pi / lead)^2``.
* ``cable{i}``: a spatial tendon from the slider through the base disc and every guide hole of
  the links proximal to its joint, ending on the first disc of link k (cables 3k..3k+2 drive
  joint k). It is a tension-only spring: the stiffness ``EA / L`` acts only above its rest
  length (a spring dead band from 0 to the rest length), set so that each cable carries
  ``cable_pretension`` on the straight pose. Coupling between joints comes from this routing:
  bending joint j changes the length of every cable crossing it.
  Guide-hole friction (capstan law): a cable crossing joint j slides through the two guide
  holes on either side of it as the joint bends. Around the holes it wraps by
  ``phi = guide_wrap + bend_j`` (the clearance wrap of a straight joint plus the joint's bend
  angle), so by the capstan equation the tensions on its two sides differ by a factor
  ``exp(mu phi)`` and the hole takes ``T (1 - exp(-mu phi))`` of a cable of tension ``T``
  (mu = ``guide_friction``; the spacer-disk model ``T_i = T_(i-1) exp(-mu phi_i)`` of tendon
  robots). That force at lever arm ``disc_radius`` opposes the joint's rotation; it is lumped
  on the joint's two hinges as dry friction (:func:`guide_friction_torque`), on top of the pin
  friction ``joint_friction``. MuJoCo has no tension-dependent friction for spatial tendons,
  so :class:`fcra_sim.twin.sim_arm.SimArm` recomputes the hinges' ``frictionloss`` from the
  measured cable tensions and joint bends at the start of every control period (20 ms,
  within which the tensions of a slow arm change little); the MJCF holds the value at
  pretension on the straight pose. Friction therefore grows with pretension, payload (the
  load-bearing cables pull harder) and posture, and proximal joints, crossed by more cables,
  have more; this is the hysteresis between motor and joint angles. The friction constraint
  is as stiff as the stops (below), so a loaded joint sticks instead of creeping as MuJoCo's
  default soft dry friction would.
* Motor i is two actuators on slider i sharing the command (motor velocity, rad/s), with gear
  ``2 pi / lead`` so actuator length is the motor angle: ``m{i}`` an integrated-velocity
  position loop (stiffness ``motor_kp``) and ``v{i}`` a velocity loop (gain ``motor_kv``, of
  damping ratio ``motor_damping_ratio``). Together they are a PI velocity drive that holds
  position at zero command. Each loop may use half of ``motor_max_torque``, so together they
  never exceed it: a cable pulling harder than ``2 pi motor_max_torque / lead`` stalls the
  motor. Joint limits are hard stops: time constant ``constraint_steps`` timesteps and
  impedance ``constraint_dmin``-``constraint_dmax`` (two, 0.99-0.999 by default; with MuJoCo's
  default 0.9-0.95 a light distal link pressed by a cable sinks several degrees into its
  stop). The hinges carry ``joint_armature``; with it and the 2 ms timestep no bounded
  command diverges the simulation (``fcra_sim.twin.stress``, ``benchmarks/bench_soak.py``).
* Integrator: ``ArmConfig.mujoco_integrator``, at the 2 ms step MuJoCo's semi-implicit Euler
  with every damping explicit (``arm.xml`` disables its implicit joint damping). Against
  a 0.5 ms ``implicitfast`` reference it tracks the joints as closely as ``implicitfast`` at
  the same 2 ms step (0.020 vs 0.021 deg RMS at 0 kg, 0.029 vs 0.030 at 2.5 kg), and the
  fastest modes it leaves explicit, the drives' loops, are well inside its stability bound
  (``(h omega)^2 + 4 zeta h omega`` = 1.3 against 4 at 2 ms; ``ArmConfig.euler_step_limit``,
  5.2 ms); it skips ``implicitfast``'s factorization, about an eighth of the step's cost.

Cable hole i of joint k lies at angle ``2 pi (n i + k) / (3 n)`` around the arm axis, so the
3n holes of a disc are evenly spaced and each joint's three cables are 120 degrees apart.
"""

from __future__ import annotations

import functools
import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from fcra_sim.config import ArmConfig

MODELS_DIR = Path(__file__).resolve().parent.parent.parent / "models"
ARM_XML = Path(__file__).with_name("arm.xml")
"""The arm's fixed MJCF part: compiler and solver choices, default classes, materials."""
SCENE_XML = Path(__file__).with_name("scene.xml")
"""What surrounds the arm: offscreen size, sky, light, camera; it includes the arm file."""


def hole_angles(cfg: ArmConfig) -> np.ndarray:
    """[3n] angle (rad) of each cable's guide hole around the arm axis, in motor order."""
    n = cfg.n_segments
    k, i = np.divmod(np.arange(3 * n), 3)
    return 2.0 * np.pi * (n * i + k) / (3 * n)


def hole_yz(cfg: ArmConfig) -> np.ndarray:
    """[3n, 2] (y, z) position of each cable's guide hole in a disc frame, m."""
    phi = hole_angles(cfg)
    return cfg.disc_radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def cable_home_lengths(cfg: ArmConfig) -> np.ndarray:
    """[3n] length of each cable on the straight pose with sliders at home, m."""
    n_crossed = np.arange(3 * cfg.n_segments) // 3  # joints proximal to the cable's own joint
    through_links = n_crossed * cfg.link_length
    return cfg.base_length + through_links + 2.0 * cfg.disc_offset


def cable_stiffness(cfg: ArmConfig) -> np.ndarray:
    """[3n] axial stiffness of each cable on the home pose, N/m (EA / length)."""
    return cfg.cable_ea / cable_home_lengths(cfg)


def cable_rest_lengths(cfg: ArmConfig) -> np.ndarray:
    """[3n] unstretched cable lengths giving ``cable_pretension`` on the home pose, m."""
    return cable_home_lengths(cfg) - cfg.cable_pretension / cable_stiffness(cfg)


def crossing_matrix(cfg: ArmConfig) -> np.ndarray:
    """[n, 3n] 1 where cable i crosses joint k (cables 3k.. of joints k and beyond), else 0."""
    k = np.arange(cfg.n_segments)[:, None]
    i = np.arange(3 * cfg.n_segments)[None, :]
    return (i >= 3 * k).astype(float)


def guide_friction_torque(
    cfg: ArmConfig, tensions: np.ndarray, bends: np.ndarray, crossing: np.ndarray | None = None
) -> np.ndarray:
    """[n] dry friction of each joint's hinges, N m, from the capstan law.

    ``joint_friction + disc_radius * sum_i T_i (1 - exp(-mu (guide_wrap + bend_k)))`` over the
    cables i crossing joint k.

    Args:
        cfg: the arm (``guide_friction`` mu, ``guide_wrap``, ``disc_radius``).
        tensions: [3n] cable tensions, N.
        bends: [n] bend angle of each joint (the angle between its two links), rad.
        crossing: [n, 3n] :func:`crossing_matrix` (computed when None).
    """
    crossing = crossing_matrix(cfg) if crossing is None else crossing
    loss = 1.0 - np.exp(-cfg.guide_friction * (cfg.guide_wrap + np.abs(bends)))
    return cfg.joint_friction + cfg.disc_radius * (loss * (crossing @ tensions))


def hinge_friction(cfg: ArmConfig) -> np.ndarray:
    """[n] the hinges' dry friction at pretension on the straight pose, N m (the MJCF value)."""
    tensions = np.full(3 * cfg.n_segments, cfg.cable_pretension)
    return guide_friction_torque(cfg, tensions, np.zeros(cfg.n_segments))


def motor_kv(cfg: ArmConfig) -> float:
    """Velocity-loop gain, N m s/rad (motor side), of damping ratio ``motor_damping_ratio``."""
    armature = cfg.motor_inertia  # rotor side: the gear cancels
    return 2.0 * cfg.motor_damping_ratio * float(np.sqrt(cfg.motor_kp * armature))


def link_inertia(cfg: ArmConfig) -> np.ndarray:
    """[3] principal inertia of a thin-walled tube link about its centre of mass, kg m^2."""
    m, L, r = cfg.link_mass, cfg.link_length, cfg.link_radius
    axial = m * r**2
    transverse = m * (6 * r**2 + L**2) / 12
    return np.array([axial, transverse, transverse])


def payload_inertia(mass: float, radius: float) -> np.ndarray:
    """[3] inertia of the payload, a solid sphere of ``mass`` kg and ``radius`` m, kg m^2."""
    return np.full(3, 2 / 5 * mass * radius**2)


Attr = str | float | int | np.ndarray | tuple[float, ...] | list[float]


def _text(value: Attr) -> str:
    """An MJCF attribute value: numbers with 6 significant digits, vectors space-separated."""
    if isinstance(value, str):
        return value
    if isinstance(value, (float, int)):
        return f"{value:.6g}"
    return " ".join([f"{x:.6g}" for x in np.asarray(value, dtype=float).ravel().tolist()])


def _add(parent: ET.Element, tag: str, cls: str | None = None, **attrs: Attr) -> ET.Element:
    """Append ``<tag class=cls attrs...>`` to ``parent``."""
    element = ET.SubElement(parent, tag)
    if cls is not None:
        element.set("class", cls)
    for key, value in attrs.items():
        element.set(key, _text(value))
    return element


def _update(element: ET.Element | None, **attrs: Attr) -> None:
    """Set attributes of an element of arm.xml or scene.xml that the generator fills."""
    if element is None:
        raise ValueError(f"{ARM_XML.name} or {SCENE_XML.name} lacks an element the generator fills")
    for key, value in attrs.items():
        element.set(key, _text(value))


def _symmetric(x: float) -> np.ndarray:
    return np.array([-x, x])


def _fill_classes(root: ET.Element, cfg: ArmConfig) -> None:
    """The numbers of arm.xml's options and default classes, from ``cfg``."""
    _update(
        root.find("option"),
        integrator=cfg.mujoco_integrator,
        timestep=cfg.timestep,
        gravity=(0, 0, -cfg.gravity),
    )
    solref = (cfg.constraint_steps * cfg.timestep, 1)  # critically damped
    solimp = (cfg.constraint_dmin, cfg.constraint_dmax, cfg.constraint_width)
    _update(
        root.find("default/joint"),
        solreffriction=solref,
        solimpfriction=solimp,
        solreflimit=solref,
        solimplimit=solimp,
    )
    gear = cfg.screw_gear

    def default(cls: str, tag: str) -> ET.Element | None:
        return root.find(f"default/default[@class='{cls}']/{tag}")

    _update(
        default("hinge", "joint"),
        damping=cfg.joint_damping,
        range=_symmetric(np.rad2deg(cfg.joint_range)),
        armature=cfg.joint_armature,
    )
    _update(
        default("slider", "joint"),
        armature=cfg.motor_inertia * gear**2,  # the rotor and screw seen from the slider
        range=_symmetric(cfg.slider_range),
    )
    _update(
        default("slider", "geom"),
        size=(cfg.slider_length / 2, cfg.slider_width / 2, cfg.slider_width / 2),
        mass=cfg.slider_mass,
    )
    _update(default("link", "geom"), size=cfg.link_radius)
    _update(default("disc", "geom"), size=(cfg.disc_outer_radius, cfg.disc_thickness / 2))
    _update(default("guide", "site"), size=cfg.guide_hole_radius)
    _update(default("cable", "tendon"), damping=cfg.cable_damping, width=cfg.cable_radius)
    _update(
        default("drive", "general"),
        gear=gear,
        forcerange=_symmetric(cfg.motor_max_torque / 2),  # half each for the two loops
    )


def _parse(path: Path) -> ET.Element:
    """The root element of an MJCF file, its comments kept."""
    return ET.parse(path, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))).getroot()


def _text_of(root: ET.Element) -> str:
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def to_xml(cfg: ArmConfig | None = None) -> str:
    """The MJCF text of the arm described by ``cfg`` (deterministic, so it can be diffed).

    arm.xml's classes and materials with their numbers from ``cfg``, then the bodies, cables,
    drives and the ``home`` keyframe (the straight pose, sliders at home); :func:`scene_xml`
    includes it in the scene.
    """
    return _arm_text(cfg or ArmConfig())


def model_fingerprint(cfg: ArmConfig | None = None) -> str:
    """16 hex digits of the SHA-256 of :func:`to_xml`'s MJCF for ``cfg``: equal fingerprints,
    equal physics models (integrator and step included). Datasets record it, so data from a
    twin whose model has changed since are not taken for this twin's."""
    return hashlib.sha256(to_xml(cfg).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=32)
def _arm_text(cfg: ArmConfig) -> str:
    """:func:`to_xml`, kept per config (frozen, so the text cannot go stale): writing the XML
    tree takes about as long as compiling it, and SimArm, sweeps and tests rebuild the same
    arm many times."""
    root = _parse(ARM_XML)
    root.set("model", _model_name(cfg))
    _fill_classes(root, cfg)
    world = _add(root, "worldbody")
    _add_base(world, cfg)
    _add_links(world, cfg)
    _add_cables(root, cfg)
    _add_drives(root, cfg)
    _add(_add(root, "keyframe"), "key", name="home", qpos=np.zeros(cfg.n_joints + cfg.n_motors))
    return _text_of(root)


def _add_base(world: ET.Element, cfg: ArmConfig) -> None:
    """The base disc with its guide holes, the base frame and the leadscrew sliders."""
    d, yz = cfg.disc_offset, hole_yz(cfg)
    disc_size = (cfg.disc_outer_radius, cfg.base_disc_thickness / 2)
    _add(world, "geom", "disc", name="base_disc", size=disc_size, pos=(-d, 0, 0))
    frame_size = (cfg.base_length / 2, cfg.base_frame_width / 2, cfg.base_frame_thickness / 2)
    frame_pos = (-d - cfg.base_length / 2, 0, -cfg.base_frame_drop)
    _add(world, "geom", name="base_frame", type="box", size=frame_size, pos=frame_pos,
         material="frame")  # fmt: skip
    for i in range(cfg.n_motors):
        _add(world, "site", "guide", name=f"base_hole{i}", pos=(-d, *yz[i]))
    for i in range(cfg.n_motors):
        slider = _add(world, "body", name=f"slider{i}", pos=(-d - cfg.base_length, *yz[i]))
        _add(slider, "joint", "slider", name=f"s{i}")
        _add(slider, "geom", "slider")
        _add(slider, "site", "guide", name=f"slider_site{i}")


def _add_links(world: ET.Element, cfg: ArmConfig) -> None:
    """The chain of links ``seg{k}`` with their hinges, discs and guide holes, the tool, the
    end-effector site and the payload body."""
    n, L, d, yz = cfg.n_segments, cfg.link_length, cfg.disc_offset, hole_yz(cfg)
    friction = hinge_friction(cfg)
    parent = world
    for k in range(n):
        seg = _add(parent, "body", name=f"seg{k}", pos=(0 if k == 0 else L, 0, 0))
        for c, axis in (("a", (0, 0, 1)), ("b", (0, 1, 0))):
            _add(seg, "joint", "hinge", name=f"j{k}{c}", axis=axis, frictionloss=friction[k])
        _add(seg, "inertial", pos=(L / 2, 0, 0), mass=cfg.link_mass, diaginertia=link_inertia(cfg))
        _add(seg, "geom", "link", name=f"link{k}", fromto=(d, 0, 0, L - d, 0, 0))
        discs = [("p", d)] + ([("d", L - d)] if k < n - 1 else [])
        for side, x in discs:  # proximal disc; distal disc but on the last link
            _add(seg, "geom", "disc", pos=(x, 0, 0))
            first = 3 * k if side == "p" else 3 * (k + 1)  # the cables it guides
            for i in range(first, 3 * n):
                _add(seg, "site", "guide", name=f"hole_{side}{k}_{i}", pos=(x, *yz[i]))
        parent = seg
    ee = (L + cfg.tool_length, 0, 0)
    _add(parent, "geom", "link", name="tool", fromto=(L - d, 0, 0, *ee), size=cfg.tool_radius)
    _add(parent, "site", name="ee", pos=ee, material="marker")
    payload = _add(parent, "body", name="payload", pos=ee)
    inertia = payload_inertia(cfg.payload, cfg.payload_radius)
    _add(payload, "inertial", pos=(0, 0, 0), mass=cfg.payload, diaginertia=inertia)
    _add(payload, "geom", type="sphere", size=cfg.payload_radius, mass=0, material="payload")


def _add_cables(root: ET.Element, cfg: ArmConfig) -> None:
    """One spatial tendon per cable: slider, base hole, the holes of the joints it crosses,
    and the first disc of its own joint's link."""
    tendons = _add(root, "tendon")
    stiffness = cable_stiffness(cfg)
    rest = cable_rest_lengths(cfg)
    for i in range(3 * cfg.n_segments):
        k = i // 3
        cable = _add(
            tendons,
            "spatial",
            "cable",
            name=f"cable{i}",
            stiffness=stiffness[i],
            springlength=f"0 {rest[i]:.9f}",
        )
        sites = [f"slider_site{i}", f"base_hole{i}"]
        for j in range(k):
            sites += [f"hole_p{j}_{i}", f"hole_d{j}_{i}"]
        sites.append(f"hole_p{k}_{i}")
        for site in sites:
            _add(cable, "site", site=site)


def _add_drives(root: ET.Element, cfg: ArmConfig) -> None:
    """Motor i: the position loop ``m{i}`` and the velocity loop ``v{i}`` on slider i."""
    actuators = _add(root, "actuator")
    act_range = _symmetric(cfg.slider_range * cfg.screw_gear)
    kv = motor_kv(cfg)
    for i in range(3 * cfg.n_segments):
        _add(
            actuators,
            "intvelocity",
            "drive",
            name=f"m{i}",
            joint=f"s{i}",
            kp=cfg.motor_kp,
            actrange=act_range,
        )
        _add(actuators, "velocity", "drive", name=f"v{i}", joint=f"s{i}", kv=kv)


def _model_name(cfg: ArmConfig) -> str:
    return f"fcra{cfg.n_segments}"


def scene_xml(cfg: ArmConfig | None = None) -> str:
    """The MJCF text of the scene (scene.xml) around the arm file ``fcra{n}.xml``."""
    cfg = cfg or ArmConfig()
    root = _parse(SCENE_XML)
    root.set("model", _model_name(cfg))
    _update(root.find("include"), file=f"{_model_name(cfg)}.xml")
    return _text_of(root)


def build_model(cfg: ArmConfig | None = None) -> mujoco.MjModel:
    """Compile the arm described by ``cfg`` (payload ``cfg.payload``) in its scene."""
    cfg = cfg or ArmConfig()
    arm = {f"{_model_name(cfg)}.xml": to_xml(cfg).encode()}
    return mujoco.MjModel.from_xml_string(scene_xml(cfg), assets=arm)


def set_payload(model: mujoco.MjModel, mass: float, radius: float) -> None:
    """Set the payload body's mass (kg) and inertia (a sphere of ``radius`` m) in place; no
    rebuild needed."""
    if not np.isfinite(mass) or mass < 0:
        raise ValueError(f"payload must be a finite mass >= 0 kg, got {mass}")
    body = model.body("payload").id
    model.body_mass[body] = mass
    model.body_inertia[body] = payload_inertia(mass, radius)


def default_model_path(n_segments: int = 3) -> Path:
    """Where the checked-in MJCF of the default arm with ``n_segments`` lives."""
    return MODELS_DIR / f"fcra{n_segments}.xml"


def default_scene_path(n_segments: int = 3) -> Path:
    """Where the checked-in scene of that arm lives (it includes the arm file)."""
    return MODELS_DIR / f"scene{n_segments}.xml"


def write_default_models() -> list[Path]:
    """Regenerate the checked-in MJCF files (models/fcra{2,3,4}.xml and scene{2,3,4}.xml)."""
    paths = []
    for n in (2, 3, 4):
        cfg = ArmConfig(n_segments=n)
        for path, text in (
            (default_model_path(n), to_xml(cfg)),
            (default_scene_path(n), scene_xml(cfg)),
        ):
            path.write_text(text)
            paths.append(path)
    return paths


def motor_joint_map(cfg: ArmConfig | None = None) -> np.ndarray:
    """[3n, 2n] motor-angle change per joint-angle change that keeps every cable's tension.

    On the straight pose, bending the joints by d_beta changes cable i's path by
    ``J_i d_beta`` (J: the tendon Jacobian on the hinge coordinates, which holds the routing
    coupling); moving slider i by ``-J_i d_beta`` restores it. In motor angles this is
    ``-(2 pi / lead) J``. It is the geometric (kinematic) map, without cable stretch; use it
    for feed-forward, excitation shaping and as a prior, not as the identified plant.
    """
    cfg = cfg or ArmConfig()
    model = build_model(cfg.replace(payload=0.0))
    data = mujoco.MjData(model)
    mujoco.mj_fwdPosition(model, data)
    hinge_dofs = [model.joint(f"j{k}{c}").dofadr[0] for k in range(cfg.n_segments) for c in "ab"]
    jac = np.zeros((model.ntendon, model.nv))
    mujoco.mju_sparse2dense(
        jac, data.ten_J, model.ten_J_rownnz, model.ten_J_rowadr, model.ten_J_colind
    )
    jac = jac[:, hinge_dofs]
    return -cfg.screw_gear * jac
