"""`fcra train`: the MLP forward and inverse models of every dataset (paper, Sec. IV-E).

For each dataset file in ``--data`` (one per payload) it trains a forward model (motor angles
-> joint angles) and an inverse model (joint angles -> motor angles) with the paper's
settings, writes ``<dataset stem>_forward.npz`` and ``<dataset stem>_inverse.npz`` to
``--out``, prints a table of train / validation / test RMSE per model (degrees for joint
outputs, motor radians for motor outputs) and writes the same as ``train.json`` there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fcra_sim import datasets


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the MLP forward and inverse models of each dataset",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("--data", type=Path, default=Path("data/loads"), help="dataset folder")
    p.add_argument("--out", type=Path, default=Path("models/mlp"), help="model folder")
    p.add_argument("--epochs", type=int, default=100, help="epochs per model (paper: 100)")
    p.add_argument("--seed", type=int, default=42, help="split/init/batch seed (paper: 42)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: small batches gain little from more, and on a "
        "busy machine extra threads slow training down)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch  # here, not at import: every `fcra` command imports this module

    from fcra_sim.training import TrainConfig, train_models

    config = TrainConfig(epochs=args.epochs, seed=args.seed)
    torch.set_num_threads(args.threads)
    paths = sorted(Path(args.data).glob("*.npz"))
    if not paths:
        print(f"fcra train: no .npz dataset files in {args.data}")
        return 2
    try:
        loaded = [(datasets.load(p), p) for p in paths]
    except datasets.DatasetError as e:
        print(f"fcra train: {e}")
        return 2
    loaded.sort(key=lambda dp: (dp[0].payload, dp[1]))
    out = Path(args.out)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with tqdm(total=2 * len(loaded) * config.epochs, unit="epoch", desc="fcra train") as bar:
        for ds, path in loaded:

            def progress(kind: str, epoch: int, train: float, val: float, name=path.stem) -> None:
                bar.set_description(f"{name} {kind}")
                bar.set_postfix(train=f"{train:.4f}", val=f"{val:.4f}")
                bar.update(1)

            trained = train_models(
                ds, config=config, on_epoch=progress, meta={"dataset": str(path)}
            )
            for result in (trained.forward, trained.inverse):
                model_path = result.model.save(out / f"{path.stem}_{result.model.kind}.npz")
                rows.append(_row(path, ds.payload, result.model.kind, model_path, result.metrics))
    report = {
        "config": dataclasses.asdict(config),
        "data": str(args.data),
        "seconds": time.perf_counter() - t0,
        "models": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "train.json").write_text(json.dumps(report, indent=2) + "\n")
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
