"""fcra_sim.control.training and `fcra train`: the paper's settings, best-val, determinism,
numpy==torch."""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from test_mlp import random_model

from controllers.mlp import MLPModel
from fcra_sim import datasets
from fcra_sim.cli import train as train_command
from fcra_sim.control.training import (
    FitResult,
    FitTask,
    TrainConfig,
    fit,
    fit_many,
    split_indices,
    to_torch,
    train_all,
    train_models,
)

torch.set_num_threads(1)

SMALL = TrainConfig(hidden=(64, 64), epochs=20, batch_size=64)


def smooth_pairs(n: int = 1500, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Motor angles [n, 6] (tens of rad), a smooth invertible map of joint angles [n, 4]."""
    rng = np.random.default_rng(seed)
    beta = rng.uniform(-0.6, 0.6, size=(n, 4))
    m = rng.normal(size=(6, 4))
    theta = 20 * beta @ m.T + 2 * np.sin(3 * beta @ m.T)
    return theta, beta


THETA, BETA = smooth_pairs()


@functools.cache
def trained(kind: str) -> FitResult:
    """The small model of THETA <-> BETA (trained once per test session)."""
    x, y = (THETA, BETA) if kind == "forward" else (BETA, THETA)
    return fit(x, y, kind=kind, payload=1.0, config=SMALL)


def test_paper_defaults():
    c = TrainConfig()
    assert (c.hidden, c.lr, c.batch_size, c.epochs, c.split, c.seed) == (
        (256, 256, 256), 1e-3, 128, 100, (0.8, 0.1, 0.1), 42,
    )  # fmt: skip
    widths = [m.out_features for m in fit(THETA[:50], BETA[:50], kind="forward",
              config=c.replace(epochs=1)).network.linears()]  # fmt: skip
    assert widths == [256, 256, 256, 4]


@settings(max_examples=30, deadline=None)
@given(st.integers(10, 5000), st.integers(0, 2**31))
def test_split_is_a_seeded_8_1_1_partition(n: int, seed: int):
    train, val, test = split_indices(n, (0.8, 0.1, 0.1), seed)
    assert len(train) + len(val) + len(test) == n
    np.testing.assert_array_equal(np.sort(np.concatenate([train, val, test])), np.arange(n))
    assert abs(len(val) - 0.1 * n) <= 1 and abs(len(test) - 0.1 * n) <= 1.5
    again = split_indices(n, (0.8, 0.1, 0.1), seed)
    np.testing.assert_array_equal(again[1], val)
    if n >= 100:
        assert not np.array_equal(split_indices(n, (0.8, 0.1, 0.1), seed + 1)[1], val)


def test_training_fits_a_smooth_map_far_below_the_baseline():
    m = trained("forward").metrics
    assert m["unit"] == "deg"
    assert (m["n_train"], m["n_val"], m["n_test"]) == (1200, 150, 150)
    assert m["baseline_test_rmse"] > 10  # degrees: the map is not trivial
    assert m["test_rmse"] < 0.1 * m["baseline_test_rmse"]
    i = trained("inverse").metrics
    assert i["unit"] == "rad"
    assert i["baseline_test_rmse"] > 5  # motor rad
    assert i["test_rmse"] < 0.1 * i["baseline_test_rmse"]
    # RMSE in degrees is the model's own error, recomputed here
    _, _, test = split_indices(len(THETA), SMALL.split, SMALL.seed)
    err = np.rad2deg(trained("forward").model(THETA[test]) - BETA[test])
    assert np.sqrt(np.mean(err**2)) == pytest.approx(m["test_rmse"], rel=1e-4)


def test_best_validation_weights_are_kept():
    cfg = SMALL.replace(lr=0.03, epochs=12)  # large steps: the validation loss goes up and down
    result = fit(THETA[:600], BETA[:600], kind="forward", config=cfg)
    history = result.metrics["val_history"]
    best = result.metrics["best_epoch"]
    assert len(history) == 12 and best == int(np.argmin(history)) + 1
    assert best < 12 and history[-1] > min(history)  # the last epoch is not the best one
    _, val, _ = split_indices(600, cfg.split, cfg.seed)
    y_std = result.network.y_std.double().numpy()
    norm_err = (result.model(THETA[:600][val]) - BETA[:600][val]) / y_std
    assert np.sqrt(np.mean(norm_err**2)) == pytest.approx(min(history), rel=1e-4)


def test_seed_determinism():
    a = fit(THETA[:300], BETA[:300], kind="forward", config=SMALL.replace(epochs=3))
    b = fit(THETA[:300], BETA[:300], kind="forward", config=SMALL.replace(epochs=3))
    c = fit(THETA[:300], BETA[:300], kind="forward", config=SMALL.replace(epochs=3, seed=7))
    for wa, wb in zip(a.model.params.weights, b.model.params.weights, strict=True):
        np.testing.assert_array_equal(wa, wb)
    assert a.metrics["val_history"] == b.metrics["val_history"]
    assert not np.array_equal(a.model.params.weights[0], c.model.params.weights[0])


def _torch32(result: FitResult, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return result.network(torch.as_tensor(x, dtype=torch.float32)).double().numpy()


def test_numpy_equals_torch():
    forward, inverse = trained("forward"), trained("inverse")
    x, y = THETA[:200], BETA[:200]
    # float32 numpy (the default) against the trained float32 torch module
    np.testing.assert_allclose(forward.model(x), _torch32(forward, x), rtol=0, atol=1e-6)
    singles = np.stack([forward.model(xi) for xi in x])
    np.testing.assert_allclose(singles, _torch32(forward, x), rtol=0, atol=1e-6)
    y_std = inverse.network.y_std.double().numpy()  # motor outputs are tens of rad
    assert np.max(np.abs(inverse.model(y) - _torch32(inverse, y)) / y_std) < 1e-6
    # float64 numpy against torch in float64 on the same weights
    exact = inverse.model.astype(np.float64)
    with torch.no_grad():
        torch64 = to_torch(inverse.model)(torch.as_tensor(y)).numpy()
    np.testing.assert_allclose(exact(y), torch64, rtol=0, atol=1e-10)


def test_to_torch_is_the_same_function():
    model = random_model("inverse")  # normalization not representable in float32
    x = np.random.default_rng(3).normal(size=(50, 6))
    with torch.no_grad():
        torch64 = to_torch(model)(torch.as_tensor(x)).numpy()
        torch32 = to_torch(model, torch.float32)(torch.as_tensor(x, dtype=torch.float32))
    np.testing.assert_allclose(model.astype(np.float64)(x), torch64, rtol=0, atol=1e-10)
    np.testing.assert_allclose(model(x), torch32.double().numpy(), rtol=1e-5, atol=1e-5)


def test_exported_file_round_trip(tmp_path: Path):
    path = trained("forward").model.save(tmp_path / "f.npz")
    loaded = MLPModel.load(path, n_segments=2, kind="forward")
    np.testing.assert_array_equal(loaded(THETA[:50]), trained("forward").model(THETA[:50]))
    assert loaded.payload == 1.0 and loaded.meta["trained_epochs"] == 20
    assert loaded.meta["config"]["hidden"] == [64, 64]
    assert loaded.meta["metrics"]["test_rmse"] == trained("forward").metrics["test_rmse"]
    train, _, _ = split_indices(len(THETA), SMALL.split, SMALL.seed)
    np.testing.assert_array_equal(loaded.x_min, THETA[train].min(axis=0))


def _dataset(payload: float, n: int = 300, seed: int = 0) -> datasets.Dataset:
    theta, beta = smooth_pairs(n, seed)
    theta9 = np.hstack([theta, theta[:, :3] * 0.5 + 1.0])
    beta6 = np.hstack([beta, beta[:, :2] ** 2])
    return datasets.Dataset(
        u=np.gradient(theta9, axis=0) / 0.02, y=beta6, motor_angles=theta9,
        time=np.arange(n) * 0.02, payload=payload, dt=0.02, meta={"seed": seed},
    )  # fmt: skip


def test_train_models_on_a_dataset():
    calls = []
    out = train_models(
        _dataset(2.0), epochs=2, config=SMALL, on_epoch=lambda *a: calls.append(a[:2])
    )
    assert (out.forward.model.n_inputs, out.forward.model.n_outputs) == (9, 6)
    assert (out.inverse.model.n_inputs, out.inverse.model.n_outputs) == (6, 9)
    assert out.forward.model.payload == out.inverse.model.payload == 2.0
    assert out.inverse.model.meta["dataset_meta"] == {"seed": 0}
    assert calls == [("forward", 1), ("inverse", 1), ("forward", 2), ("inverse", 2)]  # together


def test_models_trained_together_are_the_models_trained_alone():
    """Stacked training (padded widths, one Adam) = each model on its own, up to rounding;
    a task of another sample count trains in its own group."""
    cfg = SMALL.replace(epochs=3)
    theta2, beta2 = smooth_pairs(400, seed=5)
    tasks = [
        FitTask(THETA[:300], BETA[:300], "forward", 0.0),
        FitTask(BETA[:300], THETA[:300], "inverse", 0.0),
        FitTask(theta2, beta2, "forward", 1.0, {"tag": "other N"}),
    ]
    calls: list[tuple[int, int]] = []
    together = fit_many(tasks, config=cfg, on_epoch=lambda k, e, *_: calls.append((k, e)))
    assert sorted(calls) == [(k, e) for k in range(3) for e in (1, 2, 3)]
    for task, joint in zip(tasks, together, strict=True):
        alone = fit(task.x, task.y, kind=task.kind, payload=task.payload, config=cfg)
        assert joint.model.kind == task.kind and joint.metrics["n_train"] == len(task.x) * 0.8
        np.testing.assert_allclose(
            joint.metrics["val_history"], alone.metrics["val_history"], rtol=1e-4
        )
        for wj, wa in zip(joint.model.params.weights, alone.model.params.weights, strict=True):
            np.testing.assert_allclose(wj, wa, rtol=0, atol=1e-4)
        assert joint.metrics["best_epoch"] == alone.metrics["best_epoch"]
    assert together[2].model.meta["tag"] == "other N"


def test_models_shared_by_worker_processes_are_the_models_trained_in_one():
    """workers=2: the models split over two spawned processes (one torch thread each) come
    back in task order, equal to one process's up to rounding, every epoch reported here."""
    cfg = SMALL.replace(epochs=2)
    tasks = [
        FitTask(THETA[:300], BETA[:300], "forward", 0.0),
        FitTask(BETA[:300], THETA[:300], "inverse", 0.0, {"tag": "second"}),
        FitTask(THETA[:300] * 2, BETA[:300], "forward", 1.0),
    ]
    threads = torch.get_num_threads()
    calls: list[tuple[int, int]] = []
    shared = fit_many(tasks, config=cfg, workers=2, on_epoch=lambda k, e, *_: calls.append((k, e)))
    one = fit_many(tasks, config=cfg, workers=1)
    assert torch.get_num_threads() == threads  # the workers' thread setting stays in them
    assert sorted(calls) == [(k, e) for k in range(3) for e in (1, 2)]
    assert [r.model.payload for r in shared] == [0.0, 0.0, 1.0]
    assert shared[1].model.meta["tag"] == "second" and shared[1].model.kind == "inverse"
    for a, b in zip(shared, one, strict=True):
        for wa, wb in zip(a.model.params.weights, b.model.params.weights, strict=True):
            np.testing.assert_allclose(wa, wb, rtol=0, atol=1e-4)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        fit_many(tasks, config=cfg, workers=0)


def test_train_all_pairs_every_dataset():
    sets = [_dataset(0.0, n=200, seed=1), _dataset(2.5, n=200, seed=2)]
    pairs = train_all(sets, config=SMALL.replace(epochs=1), metas=[{"i": 0}, {"i": 1}])
    assert [(p.forward.model.payload, p.inverse.model.kind) for p in pairs] == [
        (0.0, "inverse"), (2.5, "inverse"),
    ]  # fmt: skip
    assert [p.forward.model.meta["i"] for p in pairs] == [0, 1]
    assert pairs[1].inverse.metrics["device"] == "cpu"
    with pytest.raises(ValueError, match="1 metas for 2 datasets"):
        train_all(sets, config=SMALL, metas=[{}])


def test_bad_training_input():
    with pytest.raises(ValueError, match="kind must be 'forward' or 'inverse'"):
        fit(THETA, BETA, kind="sideways")
    with pytest.raises(ValueError, match=r"need motor angles \[N, 3n\] and joint angles"):
        fit(THETA, BETA, kind="inverse")
    with pytest.raises(ValueError, match=r"same N, got \(1500, 6\), \(10, 4\)"):
        fit(THETA, BETA[:10], kind="forward")
    with pytest.raises(ValueError, match="at least 10 samples"):
        fit(THETA[:5], BETA[:5], kind="forward")
    bad = BETA.copy()
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"targets hold 1 NaN/inf values, first at \[7 2\]"):
        fit(THETA, bad, kind="forward")
    for change, match in (
        ({"epochs": 0}, "epochs must be >= 1"),
        ({"lr": 0.0}, "lr must be positive"),
        ({"split": (0.8, 0.1, 0.2)}, "split must be 3 positive fractions"),
        ({"hidden": ()}, "hidden must be"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
    ):
        with pytest.raises(ValueError, match=match):
            TrainConfig(**change)


# -- fcra train ----------------------------------------------------------------------------------
def _run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    train_command.add_parser(parser.add_subparsers())
    args = parser.parse_args(["train", *argv])
    return args.func(args)


def test_fcra_train_writes_models_table_and_json(tmp_path: Path, capsys):
    data, out = tmp_path / "loads", tmp_path / "mlp"
    datasets.save(_dataset(1.0, seed=1), data / "load_1.0kg.npz")
    datasets.save(_dataset(0.0, seed=2), data / "load_0.0kg.npz")
    assert _run_cli("--data", str(data), "--out", str(out), "--epochs", "2") == 0
    report = json.loads((out / "train.json").read_text())
    assert report["config"]["epochs"] == 2 and report["config"]["hidden"] == [256, 256, 256]
    rows = report["models"]
    assert [(r["payload"], r["kind"]) for r in rows] == [
        (0.0, "forward"), (0.0, "inverse"), (1.0, "forward"), (1.0, "inverse"),
    ]  # fmt: skip
    for r in rows:
        model = MLPModel.load(r["model"], n_segments=3, kind=r["kind"])
        assert model.payload == r["payload"]
        assert r["unit"] == ("deg" if r["kind"] == "forward" else "rad")
        assert 0 < r["test_rmse"] < r["baseline_test_rmse"] * 2
    assert sorted(p.name for p in out.glob("*.npz")) == [
        "load_0.0kg_forward.npz", "load_0.0kg_inverse.npz",
        "load_1.0kg_forward.npz", "load_1.0kg_inverse.npz",
    ]  # fmt: skip
    table = capsys.readouterr().out
    assert "load_1.0kg" in table and "baseline" in table
    assert f"{rows[0]['test_rmse']:.4f}" in table


def test_fcra_train_bad_device(tmp_path: Path, capsys):
    assert _run_cli("--data", str(tmp_path), "--device", "nonsense") == 2
    assert "--device nonsense is not usable" in capsys.readouterr().err


def test_fcra_train_bad_folder(tmp_path: Path, capsys):
    assert _run_cli("--data", str(tmp_path), "--out", str(tmp_path / "o")) == 2
    assert "no .npz dataset files" in capsys.readouterr().err
    (tmp_path / "broken.npz").write_text("x")
    assert _run_cli("--data", str(tmp_path), "--out", str(tmp_path / "o")) == 2
    assert "broken.npz" in capsys.readouterr().err
