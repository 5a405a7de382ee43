"""The closed loop on the twin: references, DDMPC tracking, metrics, the episode helper."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import DDMPCSettings, MPCWeights
from controllers.trajectory import quintic_via
from fcra_sim import ArmConfig, SimArm
from fcra_sim.control import policies as pol
from fcra_sim.control.episode import episode
from fcra_sim.control.policies import selecting_mpc
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.dataset import Dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.loop import run
from fcra_sim.reference import Reference
from fcra_sim.twin.kinematics import E_S, Kinematics
from fcra_sim.twin.model import motor_joint_map

CFG = ArmConfig()
U_MAX = np.full(CFG.n_motors, CFG.motor_max_velocity)


def collect(payload: float, n: int, seed: int):
    with SimArm(CFG, payload=payload, seed=seed) as arm:
        return collect_dataset(
            arm,
            make_excitation("prbs"),
            n,
            payload=payload,
            rng=np.random.default_rng(seed),
            meta={"arm_config": CFG.to_dict()},
        )


@pytest.fixture(scope="module")
def data_0kg():
    return collect(0.0, 4000, seed=11)


def move(start: np.ndarray, goal: np.ndarray, move_time: float, total_time: float, dt: float):
    """A quintic from ``start`` to ``goal``, then held until ``total_time`` s."""
    return Reference.via_points(np.stack([start, goal]), move_time, dt, total_time=total_time)


def test_reference_quintic_then_held():
    start, goal = np.zeros(6), np.deg2rad(np.arange(1.0, 7.0))
    ref = move(start, goal, move_time=2.0, total_time=3.0, dt=0.02)
    assert ref.y.shape == (151, 6)
    np.testing.assert_array_equal(ref.y[0], start)
    np.testing.assert_allclose(ref.y[100:], np.tile(goal, (51, 1)))
    np.testing.assert_allclose(ref.terminal, np.tile(goal, (151, 1)))
    np.testing.assert_allclose(np.diff(ref.y[:3], axis=0)[0], 0.0, atol=1e-4)  # starts at rest
    window = ref.window(148, 6)
    assert window.shape == (6, 6)
    np.testing.assert_allclose(window, np.tile(goal, (6, 1)))  # held past the end


def test_reference_via_points_are_quintic_via_with_dwells():
    points = np.deg2rad([[0.0, 0.0], [5.0, -3.0], [-2.0, 4.0]])
    np.testing.assert_array_equal(
        Reference.via_points(points, 1.0, 0.02).y, quintic_via(points, 1.0, 0.02)[1]
    )
    ref = Reference.via_points(points, 1.0, 0.02, dwell_time=0.5)
    assert ref.y.shape == (1 + 2 * (50 + 25), 2)
    np.testing.assert_array_equal(ref.y[:51], quintic_via(points[:2], 1.0, 0.02)[1])
    np.testing.assert_array_equal(ref.y[51:76], np.tile(points[1], (25, 1)))  # the dwell
    np.testing.assert_array_equal(ref.y[76:126], quintic_via(points[1:], 1.0, 0.02)[1][1:])
    np.testing.assert_array_equal(ref.terminal[:76], np.tile(points[1], (76, 1)))
    np.testing.assert_array_equal(ref.terminal[76:], np.tile(points[2], (75, 1)))


def test_reference_rejects_bad_shapes():
    with pytest.raises(ValueError, match="points"):
        Reference.via_points(np.zeros(6), 1.0, 0.02)
    with pytest.raises(ValueError, match="non-finite"):
        Reference(np.full((3, 2), np.nan), np.zeros((3, 2)), 0.02)


def test_paper_weights_are_the_papers_in_degrees():
    w = pol.paper_weights()
    deg = np.pi / 180
    assert w["Q"] * deg**2 == pytest.approx(1e4)
    assert w["S"] * deg**2 == pytest.approx(0.01)
    assert w["P"] * deg**2 == pytest.approx(0.1)
    assert (w["R"], w["F"]) == (70.0, 0.01)


def test_linear_inverse_recovers_an_affine_map():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(6, 9)), rng.normal(size=9)
    beta = rng.normal(size=(200, 6))
    inv = pol.LinearInverse.fit(beta, beta @ A + b)
    np.testing.assert_allclose(inv(beta[:3]), beta[:3] @ A + b, atol=1e-10)


def test_ddmpc_tracks_a_quintic_move_to_the_papers_start_point(data_0kg):
    mpc = pol.make_mpc(*pol.io_pairs(data_0kg.u, data_0kg.y), u_max=U_MAX)
    inverse = pol.LinearInverse.fit(data_0kg.y, data_0kg.motor_angles)
    goal = Kinematics(CFG).inverse(E_S).joint_angles
    with SimArm(CFG, payload=0.0, seed=3) as arm:
        start = arm.get_observation().joint_angles
        ref = move(start, goal, 3.0, 5.0, arm.dt)
        result = run(arm, pol.MPCPolicy(mpc, arm.dt, arm.u_max, inverse=inverse), ref)
        assert np.all(arm.last_command == 0.0)  # stopped at the end
    metrics = result.metrics()
    assert result.y.shape == (251, 6) and result.u.shape == (250, 9)
    assert metrics["failed_solves"] == 0
    # At the goal the twin's dry friction leaves a stick-slip cycle of a few tenths of a
    # degree (both formulations): the bound is on its size, not on one instant of it.
    assert metrics["final_error_deg"] < 1.0
    assert metrics["mae_deg"] < 0.5
    assert np.all(np.abs(result.u) <= U_MAX)
    assert np.all(np.isfinite(result.u_ref))
    # eq. (16) by hand
    err = np.rad2deg(result.y - goal)
    assert metrics["error_eq16"] == pytest.approx(np.sum(err**2) / 6)


def test_fixed_mpc_of_one_dataset_is_the_pool_of_one_and_the_old_names_warn(data_0kg):
    """``fixed_mpc(d)`` and ``fixed_mpc([d])`` build the same predictor and feed-forward; a
    pool of two datasets stacks both Hankel matrices (no window across them); the old
    ``single_mpc`` / ``pooled_mpc`` names warn and build the same."""
    dt = CFG.control_dt
    one, pool_of_one = pol.fixed_mpc(data_0kg, U_MAX, dt), pol.fixed_mpc([data_0kg], U_MAX, dt)
    np.testing.assert_array_equal(one.controller.G, pool_of_one.controller.G)
    np.testing.assert_array_equal(one.inverse.coef, pool_of_one.inverse.coef)
    halves = [data_0kg[:2000], data_0kg[2000:]]
    pooled = pol.fixed_mpc(halves, U_MAX, dt)
    assert not np.allclose(
        pooled.controller.G, one.controller.G
    )  # one window fewer per half boundary
    np.testing.assert_allclose(
        pooled.controller.G, one.controller.G, atol=0.05 * np.abs(one.controller.G).max()
    )
    with pytest.warns(DeprecationWarning, match="fixed_mpc"):
        old = pol.single_mpc(data_0kg, U_MAX, dt)
    np.testing.assert_array_equal(old.controller.G, one.controller.G)
    with pytest.warns(DeprecationWarning, match="fixed_mpc"):
        old_pool = pol.pooled_mpc(halves, U_MAX, dt)
    np.testing.assert_array_equal(old_pool.controller.G, pooled.controller.G)


def test_without_feedforward_the_papers_r_weight_holds_the_arm_back(data_0kg):
    """R = 70 on u - u_tar with u_tar = 0 penalizes motion itself: tracking is far worse; the
    velocity form's default R (a fifth) holds it back less."""
    goal = Kinematics(CFG).inverse(E_S).joint_angles
    mae = {}
    for name, settings in (
        ("paper", DDMPCSettings(weights=MPCWeights.paper())),
        ("default", DDMPCSettings()),
    ):
        mpc = pol.make_mpc(*pol.io_pairs(data_0kg.u, data_0kg.y), u_max=U_MAX, settings=settings)
        with SimArm(CFG, payload=0.0, seed=3) as arm:
            ref = move(arm.get_observation().joint_angles, goal, 3.0, 4.0, 0.02)
            mae[name] = run(arm, pol.MPCPolicy(mpc, arm.dt, arm.u_max), ref).metrics()["mae_deg"]
    assert mae["paper"] > 1.0
    assert mae["default"] < 0.7 * mae["paper"]


def test_online_selection_runs_during_a_task_and_is_recorded(data_0kg):
    """DDMPC with online selection on the twin: every step's choice and voted scores land in
    the RunResult; at rest before the move no score is informative and the start stays."""
    loaded = collect(2.0, 2500, seed=12)
    goal = Kinematics(CFG).inverse(E_S).joint_angles
    with SimArm(CFG, payload=2.0, seed=4) as arm:
        policy = selecting_mpc([data_0kg, loaded], arm.u_max, arm.dt, vote_steps=10)
        ref = move(arm.get_observation().joint_angles, goal, 2.0, 3.0, arm.dt)
        result = run(arm, policy, ref)
    assert result.choice.shape == (150,) and set(np.unique(result.choice)) <= {0, 1}
    assert result.scores is not None and result.scores.shape == (150, 2)
    assert np.all(np.isfinite(result.scores)) and np.all(result.scores >= 0)
    assert result.choice[0] == 0  # the initial index until a vote says otherwise
    assert result.metrics()["failed_solves"] == 0


def test_episode_connects_builds_on_the_arm_and_disconnects(data_0kg):
    """The episode builds the policy on the connected arm and the reference from where the arm
    is, runs the whole reference (the twin's end effector recorded) and disconnects."""
    mpc = pol.make_mpc(*pol.io_pairs(data_0kg.u, data_0kg.y), u_max=U_MAX)
    goal = Kinematics(CFG).inverse(E_S).joint_angles
    arm = SimArm(CFG, payload=0.0, seed=3)
    seen = {}

    def make_policy(a):
        seen["connected"] = a.connected
        return pol.MPCPolicy(mpc, a.dt, a.u_max)

    def make_reference(start):
        seen["start"] = start
        return move(start, goal, 1.0, 1.2, CFG.control_dt)

    result = episode(arm, make_policy, make_reference)
    assert seen["connected"] and not arm.connected
    assert result.u.shape == (60, 9) and result.ee.shape == (61, 3)
    np.testing.assert_array_equal(result.y_ref[0], seen["start"])


@pytest.mark.parametrize("n", [2, 3])
def test_tension_free_projector_keeps_the_joint_motions_only(n: int):
    cfg = ArmConfig(n_segments=n)
    P = pol.tension_free_projector(cfg)
    J = motor_joint_map(cfg)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P @ J, J, atol=1e-9 * np.abs(J).max())
    assert np.linalg.matrix_rank(P, tol=1e-9) == 2 * n
    # the complement pulls each joint's three cables together: it moves no joint
    w, v = np.linalg.eigh(np.eye(3 * n) - P)
    tension = v[:, w > 0.5]
    np.testing.assert_allclose(J.T @ tension, 0.0, atol=1e-9 * np.abs(J).max())


def test_feedforward_inverse_drops_the_tension_part_of_the_fit():
    """Motor angles that are a kinematic part plus a cable-tension part that grows with the
    pose (sag under load): the paper's fit keeps both, the default keeps the kinematic part
    exactly (up to the fit's offset, which the feed-forward's differences cancel)."""
    cfg = ArmConfig()
    J = motor_joint_map(cfg)  # [9, 6]
    P = pol.tension_free_projector(cfg)
    rng = np.random.default_rng(0)
    beta = rng.normal(0.0, 0.1, (500, 6))
    tension = (np.eye(9) - P) @ rng.normal(0.0, 50.0, (9, 6))  # [9, 6], no joint motion
    theta = beta @ (J + tension).T + 0.3
    ds = Dataset(
        u=np.zeros((500, 9)), y=beta, motor_angles=theta, time=np.arange(500) * 0.02,
        payload=1.0, dt=0.02, meta={"arm_config": cfg.to_dict()},
    )  # fmt: skip
    paper = pol.feedforward_inverse(ds, tension_free=False)
    np.testing.assert_allclose(paper.coef[:-1], (J + tension).T, atol=1e-8)
    default = pol.feedforward_inverse(ds)
    np.testing.assert_allclose(default.coef[:-1], J.T, atol=1e-8)
    step = beta[1] - beta[0]
    np.testing.assert_allclose(default(beta[1]) - default(beta[0]), (J @ step)[None], atol=1e-8)
    # the same projection for a model given as a callable (an MLP)
    projected = pol.Projected(paper, P)
    np.testing.assert_allclose(
        projected(beta[:3]) - projected(beta[:1]), default(beta[:3]) - default(beta[:1]), atol=1e-8
    )
