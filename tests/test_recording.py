"""Recorder: a synthetic closed-loop run logged to .rrd and read back with the real Rerun SDK."""

from __future__ import annotations

import argparse
import socket

import numpy as np
import pytest
from rrd_readback import read_component, read_scalars

from fcra_sim import ArmConfig, build_model
from fcra_sim.telemetry.geometry import drawn_rgba
from fcra_sim.telemetry.recording import (
    DEFAULT_VIEWER_URL,
    Recorder,
    add_rerun_arguments,
    recorder_factory,
)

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


def log_synthetic_step(rec: Recorder, run: dict[str, np.ndarray], k: int, **given) -> None:
    """``rec.log_step`` of step ``k`` of :func:`synthetic_run` with every field; ``given``
    replaces fields (None leaves one out)."""
    fields = {
        "u_ref": run["u_ref"][k],
        "solve_time": run["solve_time"][k],
        "scores": run["scores"][k],
        "choice": int(run["choice"][k]),
        "body_positions": run["links"][k],
    }
    rec.log_step(run["t"][k], run["y"][k], run["y_ref"][k], run["u"][k], **(fields | given))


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
            log_synthetic_step(
                rec,
                run,
                k,
                u_ref=run["u_ref"][k] if k % 2 == 0 else None,  # only on even steps
                scores=run["scores"][k] if k % 5 == 0 else None,  # re-selection every 5 steps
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


def test_log_step_only_buffers_until_flush_every(tmp_path):
    """Per step nothing reaches the recording stream: each entity is sent once per block of
    ``flush_every`` steps (as one column batch) and once more for the rest on close."""
    T, block = 1000 + 123, 500
    run = synthetic_run(T)
    with Recorder(tmp_path / "blocks.rrd", N_J, N_M, flush_every=block) as rec:
        sent: list[tuple[int, str]] = []
        send_columns = rec._rec.send_columns

        def counting(entity, indexes, columns):
            sent.append((rec.n_steps, entity))
            return send_columns(entity, indexes=indexes, columns=columns)

        rec._rec.send_columns = counting
        for k in range(T):
            log_synthetic_step(rec, run, k)
    at = sorted({n for n, _ in sent})
    assert at == [block, 2 * block, T]  # the two full blocks, then the rest on close
    per_block = [sorted(e for n, e in sent if n == m) for m in at]
    assert per_block[0] == per_block[1] == per_block[2]
    assert len(per_block[0]) == len(set(per_block[0]))  # one send per entity and block
    assert "/world/arm/links" in per_block[0] and "/solver/solve_time" in per_block[0]
    _, st = read_scalars(tmp_path / "blocks.rrd", "/solver/solve_time", timeline="time")
    np.testing.assert_array_equal(st[:, 0], run["solve_time"])


def test_needs_a_sink():
    with pytest.raises(ValueError, match="path"):
        Recorder(None, N_J, N_M)
    with pytest.raises(ValueError, match="do not also give connect"):
        Recorder(None, N_J, N_M, spawn=True, connect=DEFAULT_VIEWER_URL)


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_rerun_arguments(parser)
    return parser.parse_args(argv)


def test_live_flags_parse_into_the_recorder_factory():
    assert recorder_factory(_parse()) is Recorder and recorder_factory(None) is Recorder
    spawn = recorder_factory(_parse("--rerun-spawn"))
    assert spawn.keywords == {"spawn": True, "connect": None}
    assert recorder_factory(_parse("--rerun-connect")).keywords["connect"] == DEFAULT_VIEWER_URL
    url = "rerun+http://10.0.0.7:9876/proxy"
    assert recorder_factory(_parse("--rerun-connect", url)).keywords["connect"] == url
    with pytest.raises(SystemExit):
        _parse("--rerun-spawn", "--rerun-connect")


def test_spawn_and_connect_build_a_grpc_sink_beside_the_file(tmp_path, monkeypatch):
    """The sinks each flag gives (no viewer here: spawning is replaced by a stand-in)."""
    import rerun as rr

    built: list[tuple] = []
    spawned: list[bool] = []
    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, **kw: spawned.append(True))
    real_set_sinks = rr.RecordingStream.set_sinks

    def set_sinks(self, *sinks, **kw):
        built.append(tuple(type(s).__name__ for s in sinks))
        return real_set_sinks(self, *[s for s in sinks if isinstance(s, rr.FileSink)], **kw)

    monkeypatch.setattr(rr.RecordingStream, "set_sinks", set_sinks)
    run = synthetic_run(3)
    for argv in ((), ("--rerun-spawn",), ("--rerun-connect", DEFAULT_VIEWER_URL)):
        path = tmp_path / f"{len(argv)}.rrd"
        with recorder_factory(_parse(*argv))(path, N_J, N_M) as rec:
            for k in range(3):
                rec.log_step(run["t"][k], run["y"][k], run["y_ref"][k], run["u"][k])
        np.testing.assert_array_equal(
            read_scalars(path, "/joints/beta_1/y")[1][:, 0], run["y"][:, 0]
        )
    assert built == [("FileSink",), ("GrpcSink", "FileSink"), ("GrpcSink", "FileSink")]
    assert spawned == [True]


def test_connect_streams_to_a_grpc_server(tmp_path):
    """A Rerun gRPC server in this process stands in for a running viewer."""
    import rerun as rr

    with socket.socket() as probe:  # a free port (Rerun 0.39 reports port 0 as given)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = rr.RecordingStream("viewer-stand-in")
    url = server.serve_grpc(grpc_port=port)
    try:
        path = tmp_path / "live.rrd"
        run = synthetic_run(4)
        with Recorder(path, N_J, N_M, connect=url, flush_every=2) as rec:
            for k in range(4):
                rec.log_step(run["t"][k], run["y"][k], run["y_ref"][k], run["u"][k])
        _, y = read_scalars(path, "/joints/beta_2/y")
        np.testing.assert_array_equal(y[:, 0], run["y"][:, 1])
    finally:
        server.disconnect()


def test_arm_in_3d_from_the_twin(tmp_path):
    """Links, cables and the end effector logged from the real MuJoCo twin read back exactly.

    The recorder logs what MjData holds (positions of the last forward pass, no recompute).
    """
    import mujoco
    from scipy.spatial.transform import Rotation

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
    # cables: a capsule per straight run, from one wrap point along +Z to the next
    _, starts = read_component(path, "/world/arm/cables", "Capsules3D:translations")
    _, quats = read_component(path, "/world/arm/cables", "Capsules3D:quaternions")
    _, lengths = read_component(path, "/world/arm/cables", "Capsules3D:lengths")
    starts, quats, lengths = np.array(starts), np.array(quats), np.array(lengths)
    assert starts.shape == (5, 2 + 2 + 2 + 4 + 4 + 4 + 6 + 6 + 6, 3)  # holes crossed - 1
    ends = starts + lengths[..., None] * Rotation.from_quat(quats.reshape(-1, 4)).apply(
        [0.0, 0.0, 1.0]
    ).reshape(starts.shape)
    np.testing.assert_allclose(starts[:, :2], np.array(cable0)[:, :2], atol=1e-6)
    np.testing.assert_allclose(ends[:, :2], np.array(cable0)[:, 1:], atol=1e-5)
    _, radii = read_component(path, "/world/arm/cables", "Capsules3D:radii", timeline=None)
    np.testing.assert_allclose(radii[0], m.tendon_width[0], rtol=1e-6)
    # motor 0 turned forward: its slider moved away from the arm (-x), pulling its cable
    assert starts[-1, 0, 0] < starts[0, 0, 0] - 1e-4
    # the solids: every box geom at its world pose, with its size
    boxes = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    _, centers = read_component(path, "/world/arm/solids/boxes", "Boxes3D:centers")
    np.testing.assert_allclose(np.array(centers[-1]), d.geom_xpos[boxes], atol=1e-6)
    _, half = read_component(path, "/world/arm/solids/boxes", "Boxes3D:half_sizes", None)
    np.testing.assert_allclose(np.array(half[0]), m.geom_size[boxes], rtol=1e-6)
    # a capsule (the links) starts half its length below its centre, along its axis
    capsules = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    _, tips = read_component(path, "/world/arm/solids/capsules", "Capsules3D:translations")
    axis = d.geom_xmat[capsules].reshape(-1, 3, 3)[:, :, 2]
    below = d.geom_xpos[capsules] - axis * m.geom_size[capsules, 1:2]
    np.testing.assert_allclose(np.array(tips[-1]), below, atol=1e-6)


@pytest.mark.parametrize("command", ["run", "reproduce"])
def test_recording_commands_take_the_live_flags(command):
    from fcra_sim.cli import build_parser

    url = "rerun+http://127.0.0.1:9000/proxy"
    args = build_parser().parse_args([command, "--rerun-connect", url])
    assert recorder_factory(args).keywords == {"spawn": False, "connect": url}
    assert recorder_factory(build_parser().parse_args([command, "--rerun-spawn"])).keywords["spawn"]


def test_geoms_are_drawn_in_their_material_colours() -> None:
    """The model colours its geoms through named materials; the 3D view must draw those."""
    model = build_model(ArmConfig())
    rgba = drawn_rgba(model)
    with_material = model.geom_matid >= 0
    assert with_material.any()
    np.testing.assert_array_equal(
        rgba[with_material], model.mat_rgba[model.geom_matid[with_material]]
    )
    assert len(np.unique(rgba, axis=0)) >= 3  # links, discs, payload... not one default grey
