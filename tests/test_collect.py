"""Collection on the real twin: shapes, alignment, range, resumable parallel collection, and
what a killed or failed run leaves behind."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controllers.hankel import is_persistently_exciting
from fcra_sim import Arm, ArmConfig, ArmError, Observation, SimArm, datasets
from fcra_sim.cli import collect as collect_command
from fcra_sim.datasets.collection import (
    CollectError,
    collect_dataset,
    collect_payloads,
    file_name,
    payload_seed,
)
from fcra_sim.datasets.excitation import PRBS, RangeGuard, make_excitation
from fcra_sim.twin.model import motor_joint_map

N_SMALL = 300


def run_on_twin(payload: float, n: int, kind: str = "prbs", seed: int = 0) -> datasets.Dataset:
    with SimArm(payload=payload, seed=seed) as arm:
        return collect_dataset(
            arm, make_excitation(kind), n, payload=payload, rng=np.random.default_rng(seed),
            meta={"seed": seed, "source": "sim", "arm_config": arm.cfg.to_dict()},
        )  # fmt: skip


@pytest.fixture(scope="module")
def heavy_run() -> datasets.Dataset:
    """3000 samples (60 s) of the default excitation with the heaviest payload."""
    return run_on_twin(2.5, 3000)


def test_dataset_from_the_twin(heavy_run):
    ds, cfg = heavy_run, ArmConfig()
    assert ds.u.shape == (3000, 9) and ds.y.shape == (3000, 6)
    assert ds.motor_angles.shape == (3000, 9) and ds.time.shape == (3000,)
    assert ds.payload == 2.5 and ds.dt == cfg.control_dt
    np.testing.assert_allclose(ds.time, np.arange(3000) * cfg.control_dt, atol=1e-9)
    assert np.all(np.abs(ds.u) <= cfg.motor_max_velocity)
    meta = ds.meta
    assert meta["excitation"] == PRBS().to_dict() and meta["n_samples"] == 3000
    assert meta["arm_config"]["payload"] == 0.0 and meta["source"] == "sim"
    assert np.array(meta["guard"]["J"]).shape == (6, 9)
    assert meta["persistency"] == {
        "order": 23, "rank": 207, "needed": 207, "persistently_exciting": True,
    }  # fmt: skip


def test_twin_run_stays_in_range_and_moves_every_joint(heavy_run):
    y, R = heavy_run.y, ArmConfig().joint_range
    assert np.max(np.abs(y)) < R
    assert np.all(np.std(y, axis=0) > np.deg2rad(2.0))  # every hinge is excited
    assert is_persistently_exciting(heavy_run.u, 2 + 6 + 15)


def test_identified_map_matches_the_cable_geometry():
    """The guard's J, fitted from the twin's data (no payload), inverts the MJCF's geometric
    motor-per-joint map to within cable stretch and friction."""
    J = np.array(run_on_twin(0.0, 600).meta["guard"]["J"])
    # 0.25: capstan friction (grows with tension and bend) and creep widen the gap (0.22)
    assert np.max(np.abs(J @ motor_joint_map() - np.eye(6))) < 0.25


def test_sample_alignment_by_replay():
    """y[t] is measured before u[t] is sent: replaying u open loop on the same twin (same
    noise seed) reproduces every observation."""
    ds = run_on_twin(1.0, 200, kind="steps", seed=3)
    with SimArm(payload=1.0, seed=3) as arm:
        for t in range(ds.n_samples):
            obs = arm.get_observation()
            np.testing.assert_array_equal(obs.joint_angles, ds.y[t])
            np.testing.assert_array_equal(obs.motor_angles, ds.motor_angles[t])
            assert obs.time == ds.time[t]
            arm.send_action(ds.u[t])


class ResettingClockArm(Arm):
    """An arm whose clock restarts after 50 periods, as a MuJoCo model that went unstable
    resets itself (the twin does so only under extreme commands)."""

    def __init__(self) -> None:
        super().__init__(dt=0.02, n_motors=9, n_joints=6, u_max=200.0)
        self.steps = 0

    def _connect(self) -> None: ...

    def _disconnect(self) -> None: ...

    def _read(self) -> Observation:
        return Observation((self.steps % 50) * self.dt, np.zeros(9), np.zeros(6))

    def _write(self, u: np.ndarray) -> None:
        self.steps += 1


def test_a_simulation_that_reset_itself_is_an_error():
    with ResettingClockArm() as arm, pytest.raises(ArmError, match="clock went back at sample 50"):
        collect_dataset(arm, PRBS(), 100, payload=0.0, rng=np.random.default_rng(0))


def test_range_guard_bends_the_command_on_the_twin():
    """Driven hard to bend joint 1 (hinge a), the guarded twin stops in the guard band and
    keeps the other hinges still; unguarded, the overdriven chain buckles and the other
    hinges follow.

    Peaks over the run, and final values only for the guarded run: where a buckled chain
    ends up is chaotic (it moves with the engine's release), how far it got is not. How far
    joint 1 itself gets unguarded is set by the cable geometry (about 0.84 of the range: the
    discs' hole radius caps the bend a cable can pull), not by the guard.
    """
    G = motor_joint_map()
    push = 60.0 * G[:, 0] / np.max(np.abs(G[:, 0]))  # motor velocities, rad/s
    peak, final = {}, {}
    for guarded in (True, False):
        with SimArm(payload=0.0, seed=0) as arm:
            g = RangeGuard(arm.cfg.joint_range, J=np.linalg.pinv(G))
            peak[guarded] = np.zeros(arm.n_joints)
            for _ in range(400):  # 8 s, enough to cross the whole range twice
                obs = arm.get_observation()
                arm.send_action(
                    g.apply(push, obs.joint_angles, obs.motor_angles) if guarded else push
                )
                reach = np.abs(arm.true_joint_angles()) / arm.cfg.joint_range
                peak[guarded] = np.maximum(peak[guarded], reach)
            final[guarded] = reach
    assert 0.75 < final[True][0] < 0.9 and peak[True][0] < 0.9
    assert np.max(final[True][1:]) < 0.1 and np.max(peak[True][1:]) < 0.2
    assert np.max(peak[False][1:]) > 0.3
    assert np.max(peak[False][1:]) > 3 * np.max(peak[True][1:])


def test_collect_payloads_parallel_then_resume(tmp_path):
    out = tmp_path / "loads"
    logs: list[str] = []
    summary = collect_payloads(
        [1.5, 0.0], N_SMALL, out, seed=7, jobs=2, show_progress=False, log=logs.append
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "collect.json", "load_0.00kg.npz", "load_1.50kg.npz",
    ]  # fmt: skip
    dss = datasets.load_all(out)
    assert [ds.payload for ds in dss] == [0.0, 1.5]
    for ds in dss:
        assert ds.u.shape == (N_SMALL, 9) and ds.y.shape == (N_SMALL, 6)
        assert np.all(np.isfinite(ds.y)) and np.max(np.abs(ds.y)) < ArmConfig().joint_range
        assert ds.meta["seed"] == 7 and ds.meta["payload_seed"] == payload_seed(7, ds.payload)
        assert ds.meta["arm_config"]["payload"] == ds.payload
    assert not np.array_equal(dss[0].u, dss[1].u)  # per-payload seeds differ
    on_disk = json.loads((out / "collect.json").read_text())
    assert on_disk == summary and [f["status"] for f in on_disk["files"]] == ["collected"] * 2
    # 300 samples are more than the (m + 1) L - 1 = 229 that order L = 23 needs at least
    assert [f["persistently_exciting"] for f in on_disk["files"]] == [True, True]
    # the same command again: nothing to do, and it says so
    logs.clear()
    again = collect_payloads(
        [1.5, 0.0], N_SMALL, out, seed=7, jobs=2, show_progress=False, log=logs.append
    )
    assert [f["status"] for f in again["files"]] == ["skipped"] * 2
    # the summary keeps what the first run measured
    assert [f["seconds"] for f in again["files"]] == [f["seconds"] for f in summary["files"]]
    assert sum("skip" in line and "already collected" in line for line in logs) == 2
    np.testing.assert_array_equal(datasets.load(out / "load_0.00kg.npz").u, dss[0].u)


def test_other_settings_are_refused_then_overwritten(tmp_path):
    collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    before = (tmp_path / "load_0.50kg.npz").read_bytes()
    with pytest.raises(CollectError, match=r"(?s)load_0\.50kg\.npz was made with other settings: "
                       r"seed: file has 1, wanted 2.*--overwrite"):  # fmt: skip
        collect_payloads([0.5], N_SMALL, tmp_path, seed=2, jobs=1, show_progress=False)
    with pytest.raises(CollectError, match=r"excitation\.amplitude: file has 40\.0, wanted 30\.0"):
        collect_payloads(
            [0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False,
            excitation=PRBS(amplitude=30.0),
        )  # fmt: skip
    assert (tmp_path / "load_0.50kg.npz").read_bytes() == before  # nothing touched
    collect_payloads([0.5], N_SMALL, tmp_path, seed=2, jobs=1, show_progress=False, overwrite=True)
    assert datasets.load(tmp_path / "load_0.50kg.npz").meta["seed"] == 2


def test_file_from_before_a_new_config_field_still_counts_as_collected(tmp_path):
    """A dataset written before an ArmConfig field existed was made on the same twin when the
    field's default is what it had: resuming skips it, it is not recollected."""
    collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    path = tmp_path / "load_0.50kg.npz"
    old = datasets.load(path)
    del old.meta["arm_config"]["slider_mass"]  # a field added after the file was written
    datasets.save(old, path)
    again = collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    assert [f["status"] for f in again["files"]] == ["skipped"]
    assert "slider_mass" not in datasets.load(path).meta["arm_config"]  # the file untouched


def test_corrupt_existing_file_is_reported(tmp_path):
    (tmp_path / "load_1.00kg.npz").write_bytes(b"PK\x03\x04 half")
    with pytest.raises(CollectError, match=r"load_1\.00kg\.npz: unreadable"):
        collect_payloads([1.0], N_SMALL, tmp_path, jobs=1, show_progress=False)


def test_failed_worker_leaves_valid_files_and_rerun_completes(tmp_path, monkeypatch):
    """One payload raises partway, after leaving a temporary file as a kill would: the other
    files are complete, no broken file has a final name, and the rerun finishes the job."""
    import fcra_sim.datasets.collection as collect_module

    real = collect_module.collect_dataset

    def dies_at_one_kg(arm, excitation, n_samples, **kw):
        if kw["payload"] == 1.0:
            (tmp_path / f".{file_name(1.0)}.abcd.tmp").write_bytes(b"PK\x03\x04 partial")
            kw["progress"](n_samples // 2)
            raise RuntimeError("worker killed")
        return real(arm, excitation, n_samples, **kw)

    monkeypatch.setattr(collect_module, "collect_dataset", dies_at_one_kg)
    with pytest.raises(CollectError, match=r"(?s)1 of 3 payload\(s\) failed.*load_1\.00kg\.npz"):
        collect_payloads([0.0, 1.0, 2.0], N_SMALL, tmp_path, jobs=1, show_progress=False)
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == ["load_0.00kg.npz", "load_2.00kg.npz"]
    assert len(datasets.load_all(tmp_path)) == 2
    summary = json.loads((tmp_path / "collect.json").read_text())
    assert len(summary["failed"]) == 1 and "worker killed" in summary["failed"][0]

    monkeypatch.setattr(collect_module, "collect_dataset", real)
    logs: list[str] = []
    done = collect_payloads(
        [0.0, 1.0, 2.0], N_SMALL, tmp_path, jobs=1, show_progress=False, log=logs.append
    )
    assert [f["status"] for f in done["files"]] == ["skipped", "collected", "skipped"]
    assert any("removed 1 unfinished temporary file" in line for line in logs)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "collect.json", "load_0.00kg.npz", "load_1.00kg.npz", "load_2.00kg.npz",
    ]  # fmt: skip


KILL_SCRIPT = """
import sys
from fcra_sim.datasets.collection import collect_payloads
collect_payloads([0.0, 2.5], int(sys.argv[2]), sys.argv[1], jobs=1, show_progress=False)
"""


def test_sigkill_mid_collection_then_resume(tmp_path):
    """A real SIGKILL while the second payload runs: the first file is valid, nothing broken
    carries a final name, and the same command completes the set."""
    n = 30000  # a few seconds per payload, so the kill lands inside the second one
    cmd = [sys.executable, "-c", KILL_SCRIPT, str(tmp_path), str(n)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = tmp_path / "load_0.00kg.npz"
    deadline = time.monotonic() + 600  # a guard only: the kill follows the first file
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists(), "the first payload should have finished before the kill"
    assert datasets.load(first).n_samples == n
    assert not (tmp_path / "load_2.50kg.npz").exists()
    subprocess.run(cmd, check=True, timeout=300, capture_output=True)
    dss = datasets.load_all(tmp_path)
    assert [ds.payload for ds in dss] == [0.0, 2.5]
    summary = json.loads((tmp_path / "collect.json").read_text())
    assert [f["status"] for f in summary["files"]] == ["skipped", "collected"]
    assert not list(tmp_path.glob(".*.tmp"))


POOL_SCRIPT = """
import sys
from fcra_sim.datasets.collection import collect_payloads
if __name__ == "__main__":  # spawned workers re-import this file
    collect_payloads([0.0, 1.0, 2.0], 200000, sys.argv[1], jobs=2, show_progress=False)
"""


def test_ctrl_c_stops_the_pool_promptly(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) while two workers run:
    the run stops within seconds, starts no queued payload, and leaves no file at all."""
    script = tmp_path / "run.py"
    script.write_text(POOL_SCRIPT)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(out)],
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while not (out / "collect.json").exists() and time.monotonic() < deadline:
        if out.is_dir() and proc.poll() is None:
            time.sleep(3.0)  # the workers have started and are collecting
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert b"KeyboardInterrupt" in err
    assert sorted(p.name for p in out.iterdir()) == []


@pytest.mark.parametrize(
    ("payloads", "message"),
    [([3.0], r"payload 3\.0 kg is outside \[0, 2\.5\]"), ([0.501, 0.502], "same file name")],
)
def test_bad_payloads(tmp_path, payloads, message):
    with pytest.raises(CollectError, match=message):
        collect_payloads(payloads, N_SMALL, tmp_path, jobs=1, show_progress=False)
    assert not list(tmp_path.iterdir())


def cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    collect_command.add_parser(parser.add_subparsers())
    args = parser.parse_args(["collect", *argv])
    return args.func(args)


def test_cli(tmp_path, capsys):
    out = str(tmp_path / "d")
    common = ["--payloads", "0", "2", "--samples", "200", "--out", out, "--quiet"]
    assert cli(*common, "--jobs", "1", "--excitation", "steps", "--seed", "4") == 0
    assert "2 dataset(s)" in capsys.readouterr().out
    ds = datasets.load(Path(out) / "load_2.00kg.npz")
    assert ds.meta["excitation"]["kind"] == "steps" and ds.meta["seed"] == 4
    assert cli(*common, "--jobs", "1", "--excitation", "steps", "--seed", "5") == 1
    assert "seed: file has 4, wanted 5" in capsys.readouterr().err
    assert cli(*common, "--jobs", "0") == 1
    assert "--jobs must be >= 1" in capsys.readouterr().err


def test_file_from_another_twin_model_is_refused(tmp_path):
    """The same settings on a twin whose model changed (here the integrator; or a file that
    predates the model fingerprint) are not the same data: refused, nothing touched."""
    collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    path = tmp_path / "load_0.50kg.npz"
    with pytest.raises(CollectError, match=r"model: file has \"[0-9a-f]{16}\", wanted"):
        collect_payloads(
            [0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False,
            cfg=ArmConfig(integrator="implicitfast"),
        )  # fmt: skip
    old = datasets.load(path)
    del old.meta["model"]
    datasets.save(old, path)
    before = path.read_bytes()
    with pytest.raises(CollectError, match="does not record its twin's model"):
        collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    assert path.read_bytes() == before


def test_arm_settings_are_compared_as_the_twin_they_build(tmp_path):
    """A file collected with ``integrator = "Euler"`` resumes under the default ``"auto"``
    (Euler at the default step: the same twin); a changed field is named by itself."""
    collect_payloads(
        [0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False,
        cfg=ArmConfig(integrator="Euler"),
    )  # fmt: skip
    again = collect_payloads([0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False)
    assert [f["status"] for f in again["files"]] == ["skipped"]
    with pytest.raises(CollectError) as refused:
        collect_payloads(
            [0.5], N_SMALL, tmp_path, seed=1, jobs=1, show_progress=False,
            cfg=ArmConfig(latency_steps=4),
        )  # fmt: skip
    message = str(refused.value)
    assert "arm_config.latency_steps: file has 2, wanted 4" in message
    assert "cable_ea" not in message  # only what differs
