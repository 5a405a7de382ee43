"""Recorder: a synthetic closed-loop run logged to .rrd and read back with the real Rerun SDK."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fcra_sim.recording import Recorder, read_component, read_scalars

N_J, N_M, M = 6, 9, 4
DT = 0.02


def synthetic_run(T: int, seed: int = 0) -> dict[str, np.ndarray]:
    """[T, dim] arrays of a fake run: sines for y, noise for u, a DSA choice that switches."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    y_ref = 0.3 * np.sin(np.outer(t, np.arange(1, N_J + 1)))
    return dict(
        t=t,
        y=y_ref + 0.01 * rng.standard_normal((T, N_J)),
        y_ref=y_ref,
        u=rng.uniform(-50, 50, (T, N_M)),
        u_ref=rng.uniform(-50, 50, (T, N_M)),
        solve_time=rng.uniform(1e-4, 5e-3, T),
        scores=rng.uniform(0, 10, (T, M)),
        choice=(np.arange(T) // 7) % M,
        links=rng.uniform(-0.4, 0.4, (T, 5, 3)),
    )


def test_logged_values_read_back(tmp_path):
    T = 23  # flush_every=10 -> blocks of 10, 10, 3: values must join up across blocks
    run = synthetic_run(T)
    path = tmp_path / "sub" / "run.rrd"
    with Recorder(
        path,
        n_joints=N_J,
        n_motors=N_M,
        flush_every=10,
        dataset_names=[f"{0.5 * j} kg" for j in range(M)],
    ) as rec:
        for k in range(T):
            rec.log_step(
                run["t"][k],
                run["y"][k],
                run["y_ref"][k],
                run["u"][k],
                u_ref=run["u_ref"][k] if k % 2 == 0 else None,  # only on even steps
                solve_time=run["solve_time"][k],
                scores=run["scores"][k] if k % 5 == 0 else None,  # re-selection every 5 steps
                choice=int(run["choice"][k]),
                body_positions=run["links"][k],
            )
        assert rec.n_steps == T
    assert path.stat().st_size > 0

    steps, y1 = read_scalars(path, "/joints/beta_1/y")
    np.testing.assert_array_equal(steps, np.arange(T))
    np.testing.assert_array_equal(y1[:, 0], run["y"][:, 0])
    for i in range(N_J):
        _, y = read_scalars(path, f"/joints/beta_{i + 1}/y")
        _, yr = read_scalars(path, f"joints/beta_{i + 1}/y_ref")
        np.testing.assert_array_equal(y[:, 0], run["y"][:, i])
        np.testing.assert_array_equal(yr[:, 0], run["y_ref"][:, i])
    for j in range(N_M):
        _, u = read_scalars(path, f"/motors/theta_{j + 1}/u")
        np.testing.assert_array_equal(u[:, 0], run["u"][:, j])
    steps_ref, u_ref9 = read_scalars(path, "/motors/theta_9/u_ref")
    np.testing.assert_array_equal(steps_ref, np.arange(0, T, 2))
    np.testing.assert_array_equal(u_ref9[:, 0], run["u_ref"][::2, 8])

    times, st = read_scalars(path, "/solver/solve_time", timeline="time")
    np.testing.assert_allclose(times, run["t"], atol=1e-9)
    np.testing.assert_array_equal(st[:, 0], run["solve_time"])

    s_steps, scores = read_scalars(path, "/dsa/scores")
    np.testing.assert_array_equal(s_steps, np.arange(0, T, 5))
    np.testing.assert_array_equal(scores, run["scores"][::5])
    _, choice = read_scalars(path, "/dsa/choice")
    np.testing.assert_array_equal(choice[:, 0], run["choice"])

    _, strips = read_component(path, "/world/arm/links", "LineStrips3D:strips")
    chains = np.array([row[0] for row in strips])  # one strip per step, float32 in Rerun
    np.testing.assert_allclose(chains, run["links"], atol=1e-6)
    _, ee = read_component(path, "/world/arm/end_effector", "Points3D:positions")
    np.testing.assert_allclose(np.array(ee)[:, 0], run["links"][:, -1], atol=1e-6)
    _, path_rows = read_component(path, "/world/ee_path", "LineStrips3D:strips", timeline=None)
    np.testing.assert_allclose(np.array(path_rows[0][0]), run["links"][:, -1], atol=1e-6)


def test_blueprint_is_stored_and_missing_entity_is_a_clear_error(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "bp.rrd"
    run = synthetic_run(3)
    with Recorder(path, N_J, N_M) as rec:
        for k in range(3):
            rec.log_step(run["t"][k], run["y"][k], run["y_ref"][k], run["u"][k])
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert [r.application_id for r in reader.recordings()] == ["fcra"]
    with pytest.raises(KeyError, match="/dsa/scores"):
        read_scalars(path, "/dsa/scores")  # never given -> no rows, and the message says so


def test_log_step_is_cheap(tmp_path):
    """The per-step call only buffers; a 1000-step run with every field costs little."""
    T = 1000
    run = synthetic_run(T)
    with Recorder(tmp_path / "speed.rrd", N_J, N_M, flush_every=500) as rec:
        per_step = []
        for k in range(T):
            t0 = time.perf_counter()
            rec.log_step(
                run["t"][k],
                run["y"][k],
                run["y_ref"][k],
                run["u"][k],
                u_ref=run["u_ref"][k],
                solve_time=run["solve_time"][k],
                scores=run["scores"][k],
                choice=int(run["choice"][k]),
                body_positions=run["links"][k],
            )
            per_step.append(time.perf_counter() - t0)
    # Median excludes the two block flushes; generous bound for a loaded CI machine.
    assert np.median(per_step) < 100e-6


def test_needs_a_sink():
    with pytest.raises(ValueError, match="path"):
        Recorder(None, N_J, N_M)


def test_arm_in_3d_from_the_twin(tmp_path):
    """Links, cables and the end effector logged from the real MuJoCo twin read back exactly.

    The recorder logs what MjData holds (positions of the last forward pass, no recompute).
    """
    from fcra_sim import SimArm

    path = tmp_path / "twin.rrd"
    ee, cable0, chain = [], [], []
    with (
        SimArm(seed=0) as arm,
        Recorder(path, arm.n_joints, arm.n_motors, arm_model=arm.model) as rec,
    ):
        m, d = arm.model, arm.data
        u = np.zeros(arm.n_motors)
        u[0] = 60.0
        for _ in range(5):
            obs = arm.get_observation()
            sent = arm.send_action(u)
            rec.log_step(obs.time, obs.joint_angles, np.zeros(arm.n_joints), sent, data=d)
            chain.append(d.xpos[[m.body(f"seg{k}").id for k in range(3)]].copy())
            ee.append(d.site_xpos[m.site("ee").id].copy())
            sites = ("slider_site0", "base_hole0", "hole_p0_0")
            cable0.append([d.site_xpos[m.site(s).id].copy() for s in sites])
    _, links = read_component(path, "/world/arm/links", "LineStrips3D:strips")
    links = np.array([row[0] for row in links])  # [T, 3 joint centres + ee, 3]
    assert links.shape == (5, 4, 3)
    np.testing.assert_allclose(links[:, :3], chain, atol=1e-6)
    np.testing.assert_allclose(links[:, 3], ee, atol=1e-6)
    _, cables = read_component(path, "/world/arm/cables", "LineStrips3D:strips")
    assert [len(c) for c in cables[0]] == [3, 3, 3, 5, 5, 5, 7, 7, 7]  # holes crossed per joint
    np.testing.assert_allclose(np.array([row[0] for row in cables]), cable0, atol=1e-6)
    # motor 0 turned forward: its slider moved away from the arm (-x), pulling its cable
    assert cables[-1][0][0][0] < cables[0][0][0][0] - 1e-4
