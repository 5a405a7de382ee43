"""`fcra train`: train the MLP forward and inverse models of each dataset.

For each dataset file in ``--data`` (one per payload; paper, Sec. IV-E) it trains a forward
model (motor angles -> joint angles) and an inverse model (joint angles -> motor angles) with
the paper's settings, writes ``<dataset stem>_forward.npz`` and ``<dataset stem>_inverse.npz``
to ``--out``, prints a table of train / validation / test RMSE per model (degrees for joint
outputs, motor radians for motor outputs) and writes the same as ``train.json`` there. All
models train together (stacked networks, see :mod:`fcra_sim.control.training`), each with a
progress bar, on ``--device`` (default: cuda when torch sees a GPU, else cpu); on a CPU
``--jobs`` processes (default one per core) share them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fcra_sim import storage
from fcra_sim.cli import add_command, fail
from fcra_sim.datasets import dataset as datasets


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--data", type=Path, default=Path("data/loads"), help="dataset folder")
    p.add_argument("--out", type=Path, default=Path("models/mlp"), help="model folder")
    p.add_argument("--epochs", type=int, default=100, help="epochs per model (paper: 100)")
    p.add_argument("--seed", type=int, default=42, help="split/init/batch seed (paper: 42)")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="CPU: processes that share the models, one torch thread each (default: one per "
        "core); 1 trains in this process on --threads",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads with --jobs 1 (default: torch's, one per core)",
    )
    p.add_argument(
        "--device",
        default=None,
        help="torch device, e.g. cpu, cuda, cuda:1 (default: cuda when available, else cpu)",
    )


def run(args: argparse.Namespace) -> int:
    try:  # here, not at import: training needs the [train] extra (torch), --help does not
        from fcra_sim.control.training import TrainConfig, train_all
    except ModuleNotFoundError as exc:
        return fail(args, exc)
    import torch  # there: training imported it

    config = TrainConfig(epochs=args.epochs, seed=args.seed)
    jobs = args.jobs if args.jobs is not None else os.cpu_count() or 1
    if jobs < 1:
        return fail(args, f"--jobs must be >= 1, got {jobs}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    try:
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as e:
        return fail(args, f"--device {device} is not usable here: {e}")
    paths = sorted(Path(args.data).glob("*.npz"))
    if not paths:
        return fail(args, f"no .npz dataset files in {args.data}")
    try:
        loaded = [(datasets.load(p), p) for p in paths]
    except datasets.DatasetError as e:
        return fail(args, e)
    loaded.sort(key=lambda dp: (dp[0].payload, dp[1]))
    out = Path(args.out)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    names = [f"{path.stem} {kind}" for _, path in loaded for kind in ("forward", "inverse")]
    width = max(len(n) for n in names)
    bars = [
        tqdm(total=config.epochs, unit="epoch", desc=name.ljust(width), position=i, leave=True)
        for i, name in enumerate(names)
    ]

    def progress(model: int, epoch: int, train: float, val: float) -> None:
        bars[model].set_postfix(train=f"{train:.4f}", val=f"{val:.4f}", refresh=False)
        bars[model].update(1)

    where = f"{jobs} processes" if device == "cpu" and jobs > 1 else device
    print(f"fcra train: {len(names)} models together on {where}, {config.epochs} epochs")
    try:
        trained = train_all(
            [ds for ds, _ in loaded],
            config=config,
            on_epoch=progress,
            metas=[{"dataset": str(path)} for _, path in loaded],
            device=device,
            workers=jobs,
        )
    finally:
        for bar in bars:
            bar.close()
    for (ds, path), pair in zip(loaded, trained, strict=True):
        for result in (pair.forward, pair.inverse):
            model_path = storage.write_npz(
                out / f"{path.stem}_{result.model.kind}.npz", **result.model.arrays()
            )
            rows.append(_row(path, ds.payload, result.model.kind, model_path, result.metrics))
    report = {
        "config": dataclasses.asdict(config),
        "device": device,
        "data": str(args.data),
        "seconds": time.perf_counter() - t0,
        "models": rows,
    }
    storage.write_json(out / "train.json", report)
    print(format_table(rows))
    print(f"models and train.json written to {out} in {report['seconds']:.1f} s")
    return 0


def _row(
    dataset: Path, payload: float, kind: str, model: Path, metrics: dict[str, Any]
) -> dict[str, Any]:
    return {"dataset": str(dataset), "payload": payload, "kind": kind, "model": str(model),
            **metrics}  # fmt: skip


def format_table(rows: list[dict[str, Any]]) -> str:
    """One line per model: dataset, payload, kind, RMSEs (train, val, test, mean predictor)."""
    header = (
        f"{'dataset':<24} {'kg':>5} {'model':<8} {'unit':<4} {'train':>9} {'val':>9} "
        f"{'test':>9} {'baseline':>9} {'best ep':>7} {'s':>7}"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{Path(r['dataset']).stem:<24} {r['payload']:>5.2f} {r['kind']:<8} {r['unit']:<4} "
            f"{r['train_rmse']:>9.4f} {r['val_rmse']:>9.4f} {r['test_rmse']:>9.4f} "
            f"{r['baseline_test_rmse']:>9.4f} {r['best_epoch']:>7d} {r['seconds']:>7.1f}"
        )
    return "\n".join(lines)
