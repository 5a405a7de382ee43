"""MLP inference speed: numpy (controllers.mlp) against torch, and the cost of training.

Run by hand (not by CI):

    .venv/bin/python benchmarks/bench_mlp.py [--model models/mlp/X_inverse.npz] [--train]

Prints medians and ratios and writes ``benchmarks/results/bench_mlp.json``:

- single-call latency (one [in] vector, the control loop's case): numpy float32 (default),
  numpy float64, torch float32 with ``no_grad`` and one thread;
- batch throughput (samples/s) for B = 6 (an MPC horizon) and B = 10000;
- the feed-forward u_tar through the model (``controllers.selection.feedforward_velocity``)
  for a 6-step horizon;
- equality: max |numpy - torch| in the model's output units and relative to the output std;
- with ``--train``: the paper-size training set (6 datasets x forward + inverse = 12 models,
  3 x 256, batch 128, N = 120000 samples each, 96000 in the training split) trained by
  :func:`fcra_sim.control.training.train_all` in ``--jobs`` worker processes (default one
  per core; stacked networks, one torch thread each) for ``--epochs`` epochs (default 3),
  split into its steady epoch (the median of epochs 2 on) and the fixed part once per run
  (set-up, metrics, export): the paper's 100 epochs are the fixed part plus 100 steady
  epochs (stated as such in the output); ``--full`` trains all 100 (measured, not
  extrapolated). Two baselines run in this process: all 12 as one stacked network in this
  process on ``--threads`` torch threads (2 epochs), and the sequential training of before
  (:func:`sequential_epoch`: one ``nn.Sequential`` model after the other, the loop ``fit``
  ran until the models were batched; ``--baseline-models`` of them timed, scaled to 12).
  ``--device``: where the trainings run (default cpu). The training records its own
  ``machine``; a run without ``--train`` keeps the file's earlier ``training`` entry.

Without ``--model`` it uses a paper-size inverse model (6 -> 256 x 3 -> 9) with random
weights and motor-radian-scale outputs; the speed does not depend on the weights.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from controllers.mlp import MLPModel
from controllers.selection import feedforward_velocity
from fcra_sim.control.training import TrainConfig, split_indices, to_torch, train_all
from fcra_sim.parallel import machine

RESULTS = Path(__file__).parent / "results" / "bench_mlp.json"


def paper_size_model(seed: int = 0) -> MLPModel:
    rng = np.random.default_rng(seed)
    dims = [6, 256, 256, 256, 9]
    weights = [rng.normal(size=(o, i)) / np.sqrt(i) for i, o in itertools.pairwise(dims)]
    biases = [rng.normal(size=o) * 0.1 for o in dims[1:]]
    return MLPModel(
        weights, biases, np.zeros(6), np.full(6, 0.3), rng.normal(size=9) * 20,
        np.full(9, 25.0), kind="inverse", n_segments=3, payload=0.0,
        meta={"trained_epochs": 1},
    )  # fmt: skip


def call_times_us(f: Callable[[], object], calls: int, repeats: int) -> np.ndarray:
    """[repeats] mean time of one call in each repeat of `calls` calls, microseconds."""
    f()
    times = np.empty(repeats)
    for r in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            f()
        times[r] = (time.perf_counter() - t0) / calls * 1e6
    return times


def latency(f: Callable[[], object], repeats: int) -> dict[str, float]:
    """Median and best repeat (the best is what a quiet machine gives), us per call."""
    t = call_times_us(f, 2000, repeats)
    return {"median_us": float(np.median(t)), "min_us": float(t.min())}


def samples_per_s(f: Callable[[np.ndarray], object], x: np.ndarray, repeats: int) -> float:
    """Median throughput of f on the batch x."""
    t = call_times_us(lambda: f(x), max(3, 20000 // len(x)), repeats)
    return float(len(x) / np.median(t) * 1e6)


def bench_inference(model: MLPModel, repeats: int) -> dict:
    exact = model.astype(np.float64)
    t32, t64 = to_torch(model, torch.float32), to_torch(model, torch.float64)
    rng = np.random.default_rng(1)
    x = rng.normal(size=model.n_inputs) * 0.3
    xt = torch.as_tensor(x, dtype=torch.float32)
    out = np.empty(model.n_outputs)
    with torch.no_grad():
        single = {
            "numpy_float32": latency(lambda: model(x), repeats),
            "numpy_float32_out": latency(lambda: model(x, out=out), repeats),
            "numpy_float64": latency(lambda: exact(x), repeats),
            "torch_float32": latency(lambda: t32(xt), repeats),
        }
        batch = {}
        for b in (6, 10000):
            xb = rng.normal(size=(b, model.n_inputs)) * 0.3
            batch[str(b)] = {
                "numpy_float32_samples_per_s": samples_per_s(model, xb, repeats),
                "torch_float32_samples_per_s": samples_per_s(
                    t32, torch.as_tensor(xb, dtype=torch.float32), repeats
                ),
            }
        xe = rng.normal(size=(1000, model.n_inputs)) * 0.3
        y32 = t32(torch.as_tensor(xe, dtype=torch.float32)).double().numpy()
        y64 = t64(torch.as_tensor(xe)).numpy()
    y_std = model.params.y_std
    equality = {
        "numpy32_vs_torch32_max_abs": float(np.abs(model(xe) - y32).max()),
        "numpy32_vs_torch32_max_rel_to_std": float((np.abs(model(xe) - y32) / y_std).max()),
        "numpy64_vs_torch64_max_abs": float(np.abs(exact(xe) - y64).max()),
        "torch32_vs_torch64_max_abs": float(np.abs(y32 - y64).max()),
    }
    reference = {}
    if model.kind == "inverse":
        y_ref = rng.normal(size=(6, model.n_inputs)) * 0.3
        y_now = rng.normal(size=model.n_inputs) * 0.3
        u_max = np.full(model.n_outputs, 200.0)
        reference["feedforward_velocity_l6"] = latency(
            lambda: feedforward_velocity(model, y_now, y_ref, 0.02, -u_max, u_max), repeats
        )
    return {"single_call": single, "batch": batch, "equality": equality, **reference}


def paper_datasets(n: int = 120_000, count: int = 6) -> list[SimpleNamespace]:
    """``count`` synthetic datasets of the paper's size: joint angles [n, 6] rad and motor
    angles [n, 9] rad of a smooth map (the speed does not depend on the values)."""
    rng = np.random.default_rng(0)
    out = []
    for d in range(count):
        beta = rng.uniform(-0.6, 0.6, size=(n, 6))
        theta = 20 * beta @ rng.normal(size=(9, 6)).T + 2 * np.sin(beta @ rng.normal(size=(9, 6)).T)
        out.append(SimpleNamespace(motor_angles=theta, y=beta, payload=0.5 * d, meta={}))
    return out


def sequential_epoch(x: np.ndarray, y: np.ndarray, config: TrainConfig) -> tuple[float, float]:
    """Wall and CPU seconds of one epoch of one model as ``fit`` trained before the
    batching: an ``nn.Sequential`` MLP, Adam, the normalized RMSE, a validation pass (the
    baseline)."""
    from torch import nn

    train, val, _ = split_indices(len(x), config.split, config.seed)
    xs = torch.as_tensor((x - x[train].mean(0)) / x[train].std(0), dtype=torch.float32)
    ys = torch.as_tensor((y - y[train].mean(0)) / y[train].std(0), dtype=torch.float32)
    widths = [x.shape[1], *config.hidden, y.shape[1]]
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(widths)):
        layers += [nn.Linear(a, b)] + ([nn.ReLU()] if i < len(widths) - 2 else [])
    net = nn.Sequential(*layers)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    x_train, y_train = xs[train], ys[train]
    order = torch.Generator().manual_seed(config.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    for batch in torch.randperm(len(x_train), generator=order).split(config.batch_size):
        optimizer.zero_grad(set_to_none=True)
        loss = torch.sqrt(torch.mean((net(x_train[batch]) - y_train[batch]) ** 2))
        loss.backward()
        optimizer.step()
        loss.item()
    with torch.no_grad():
        torch.sqrt(torch.mean((net(xs[val]) - ys[val]) ** 2)).item()
    return time.perf_counter() - t0, time.process_time() - c0


def timed_training(
    data: list[SimpleNamespace], config: TrainConfig, device: str, workers: int
) -> dict:
    """Wall and CPU seconds of ``train_all`` on ``data``: the whole run, its steady epoch
    (median of epochs 2 on: epoch 1 carries the first touch of the buffers) and the fixed
    part around the epochs (set-up, metrics over every split, export). CPU time is this
    process's and its children's (the workers are spawned processes)."""
    n_models = 2 * len(data)
    ends: list[float] = []  # wall clock at the end of each epoch (the last model's report)

    def on_epoch(model: int, epoch: int, train: float, val: float) -> None:
        if model == n_models - 1:
            ends.append(time.perf_counter())

    t0, c0 = time.perf_counter(), _cpu_s()
    trained = train_all(data, config=config, device=device, on_epoch=on_epoch, workers=workers)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    epoch_s = float(np.median(np.diff(ends)))
    return {
        "workers": workers,
        "epochs": config.epochs,
        "wall_s": wall,
        "cpu_s": cpu,
        "epoch_s": epoch_s,
        "fixed_s": wall - config.epochs * epoch_s,
        "n_train_per_model": trained[0].forward.metrics["n_train"],
    }


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def bench_training(
    epochs: int, full: bool, device: str, workers: int, baseline_models: int = 12
) -> dict:
    """The paper's 12-model set trained by ``workers`` processes (measured), against two
    baselines in this process: one process on this process's torch threads (the stacked
    network alone, 2 epochs) and the sequential loop of before (one epoch of the first
    ``baseline_models`` models, scaled to 12: forward and inverse alternate).

    100 epochs are ``fixed + 100 x steady epoch`` unless ``full`` trains them all (measured).
    """
    data = paper_datasets()
    n_models = 2 * len(data)
    config = TrainConfig(epochs=100 if full else max(epochs, 2))
    pairs = [xy for ds in data for xy in ((ds.motor_angles, ds.y), (ds.y, ds.motor_angles))]
    seq = np.array([sequential_epoch(x, y, config) for x, y in pairs[:baseline_models]])
    seq_epoch, seq_cpu = seq.sum(axis=0) * n_models / baseline_models
    one = timed_training(data, config.replace(epochs=2), device, workers=1)
    run = timed_training(data, config, device, workers)
    total = run["wall_s"] if full else run["fixed_s"] + 100 * run["epoch_s"]
    return {
        "machine": machine(),
        "n_models": n_models,
        "n_train_per_model": run["n_train_per_model"],
        "torch_threads_one_process": torch.get_num_threads(),
        "device": device,
        "workers": workers,
        "sequential_one_epoch_all_models_s": seq_epoch,
        "sequential_one_epoch_all_models_cpu_s": seq_cpu,
        "one_process": one,
        "batched": run,
        "speedup_per_epoch_over_sequential": seq_epoch / run["epoch_s"],
        "speedup_per_epoch_over_one_process": one["epoch_s"] / run["epoch_s"],
        "load_average_1min_after": os.getloadavg()[0],
        "paper_100_epochs_sequential_s": 100 * seq_epoch,
        "paper_100_epochs_one_process_s": one["fixed_s"] + 100 * one["epoch_s"],
        "paper_100_epochs_batched_s": total,
        "paper_100_epochs_batched": "measured"
        if full
        else f"fixed part + 100 x the median of epochs 2-{config.epochs}, measured",
        "paper_100_epochs_sequential": f"extrapolated from 1 epoch of {baseline_models} of the "
        f"{n_models} models",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, help="a model .npz (default: random, paper size)")
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--train", action="store_true", help="also time the paper's training")
    parser.add_argument(
        "--epochs", type=int, default=3, help="batched epochs timed (--train; at least 2)"
    )
    parser.add_argument("--full", action="store_true", help="--train: all 100 epochs, batched")
    parser.add_argument(
        "--threads", type=int, default=1, help="--train: torch threads of the one-process run"
    )
    parser.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1,
        help="--train: worker processes of the measured run (default: one per core)",
    )  # fmt: skip
    parser.add_argument("--device", default="cpu", help="device of the batched training")
    parser.add_argument(
        "--baseline-models", type=int, default=12,
        help="--train: models of the sequential baseline timed (scaled to 12; default all)",
    )  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = MLPModel.load(args.model) if args.model else paper_size_model()
    results = {
        "model": str(args.model or "random paper-size inverse model"),
        "shape": f"{model.n_inputs} -> {model.hidden} -> {model.n_outputs}",
        "machine": machine(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "load_average_1min": os.getloadavg()[0],
        **bench_inference(model, args.repeats),
    }
    single = results["single_call"]
    print(f"model {results['shape']}  ({results['model']})")
    print(f"single call, us per call: {'median':>8} {'best':>8}")
    for k, v in single.items():
        print(f"  {k:<24} {v['median_us']:8.2f} {v['min_us']:8.2f}")
    ratio = single["torch_float32"]["median_us"] / single["numpy_float32"]["median_us"]
    print(f"  torch / numpy_float32 (median) {ratio:.2f}x")
    for b, r in results["batch"].items():
        ratio = r["numpy_float32_samples_per_s"] / r["torch_float32_samples_per_s"]
        print(
            f"batch {b:>5}: numpy {r['numpy_float32_samples_per_s']:12.0f}/s  torch "
            f"{r['torch_float32_samples_per_s']:12.0f}/s  numpy/torch {ratio:.2f}x"
        )
    if "feedforward_velocity_l6" in results:
        r = results["feedforward_velocity_l6"]
        print(f"feedforward_velocity (l=6): median {r['median_us']:.2f} us, best "
              f"{r['min_us']:.2f} us")  # fmt: skip
    for k, v in results["equality"].items():
        print(f"{k:<36} {v:.3e}")
    if args.train:
        torch.set_num_threads(args.threads)
        results["training"] = t = bench_training(
            args.epochs, args.full, args.device, args.jobs, args.baseline_models
        )
        one, run = t["one_process"], t["batched"]
        print(
            f"training, {t['n_models']} models x {t['n_train_per_model']} samples, batch 128, "
            f"on {t['device']}:\n"
            f"  one epoch of all models: {t['workers']} worker process(es) {run['epoch_s']:.1f} s"
            f" (+ {run['fixed_s']:.1f} s once); one process on {t['torch_threads_one_process']}"
            f" thread(s) {one['epoch_s']:.1f} s (x{t['speedup_per_epoch_over_one_process']:.2f});"
            f" sequential {t['sequential_one_epoch_all_models_s']:.1f} s "
            f"(x{t['speedup_per_epoch_over_sequential']:.2f})\n"
            f"  100 epochs: {t['paper_100_epochs_batched_s'] / 60:.1f} min "
            f"({t['paper_100_epochs_batched']}); one process "
            f"{t['paper_100_epochs_one_process_s'] / 60:.1f} min, sequential "
            f"{t['paper_100_epochs_sequential_s'] / 60:.1f} min "
            f"({t['paper_100_epochs_sequential']})"
        )
    elif RESULTS.exists() and "training" in (earlier := json.loads(RESULTS.read_text())):
        results["training"] = earlier["training"]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written {RESULTS}")


if __name__ == "__main__":
    main()
