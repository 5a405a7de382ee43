"""Training the MLP forward and inverse models with PyTorch (paper, Sec. IV-E).

Per dataset (one per payload) two models are fitted, exactly as the paper says: 3 hidden
layers of 256 (ReLU), RMSE loss, Adam with learning rate 1e-3, batch 128, 100 epochs, a
random 8:1:1 train/validation/test split with seed 42, and the weights of the epoch with the
lowest validation loss kept. Inputs and outputs are normalized with the mean and standard
deviation of the training split; the loss is the RMSE of the normalized outputs.

- forward model: motor angles [3n] rad -> joint angles [2n] rad;
- inverse model: joint angles [2n] rad -> motor angles [3n] rad.

The result is a :class:`controllers.mlp.MLPModel` (numpy inference, saved as ``.npz``), so
only training needs torch. Metrics are in degrees for joint-angle outputs and in motor
radians for motor-angle outputs. Training is deterministic for a given seed and thread count.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from controllers.mlp import MLPModel

EpochCallback = Callable[[int, float, float], None]
"""Called after each epoch with (epoch from 1, train RMSE, validation RMSE), normalized units."""

_UNITS = {"forward": "deg", "inverse": "rad"}  # RMSE unit of each kind's outputs
_MIN_STD = 1e-12  # a (near-)constant column is normalized by 1 instead of its std


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; the defaults are the paper's.

    Attributes:
        hidden: widths of the hidden layers.
        lr: Adam learning rate.
        batch_size: samples per gradient step.
        epochs: passes over the training split.
        split: train, validation, test fractions (sum 1).
        seed: seeds the split, the initial weights and the batch order.
    """

    hidden: tuple[int, ...] = (256, 256, 256)
    lr: float = 1e-3
    batch_size: int = 128
    epochs: int = 100
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    seed: int = 42

    def __post_init__(self) -> None:
        problems = []
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            problems.append(f"hidden must be >= 1 positive widths, got {self.hidden}")
        if not self.lr > 0:
            problems.append(f"lr must be positive, got {self.lr}")
        if self.batch_size < 1:
            problems.append(f"batch_size must be >= 1, got {self.batch_size}")
        if self.epochs < 1:
            problems.append(f"epochs must be >= 1, got {self.epochs}")
        if len(self.split) != 3 or min(self.split) <= 0 or abs(sum(self.split) - 1) > 1e-9:
            problems.append(f"split must be 3 positive fractions summing to 1, got {self.split}")
        if problems:
            raise ValueError("TrainConfig: " + "; ".join(problems))

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


@dataclass
class FitResult:
    """One trained model.

    Attributes:
        model: the best-validation model, numpy inference.
        network: the same weights as a torch module (physical units in and out).
        metrics: ``train_rmse``, ``val_rmse``, ``test_rmse`` and ``baseline_test_rmse``
            (predicting the training mean) in ``unit`` (deg or rad); ``best_epoch``,
            ``epochs``, ``val_history`` (normalized validation RMSE per epoch), ``n_train``,
            ``n_val``, ``n_test``, ``seconds``.
    """

    model: MLPModel
    network: NormalizedMLP
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrainedModels:
    """The forward and inverse models of one dataset."""

    forward: FitResult
    inverse: FitResult


class DatasetLike(Protocol):
    """What :func:`train_models` reads (``fcra_sim.datasets.Dataset`` has it)."""

    motor_angles: np.ndarray
    y: np.ndarray
    payload: float


class NormalizedMLP(nn.Module):
    """``y = y_mean + y_std * net((x - x_mean) / x_std)``: the network in physical units."""

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: tuple[int, ...],
        x_mean: np.ndarray,
        x_std: np.ndarray,
        y_mean: np.ndarray,
        y_std: np.ndarray,
    ):
        super().__init__()
        widths = [n_in, *hidden, n_out]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            layers.append(nn.Linear(a, b))
            if i < len(widths) - 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)
        for name, v in (("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean),
                        ("y_std", y_std)):  # fmt: skip
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.x_mean) / self.x_std) * self.y_std + self.y_mean

    def linears(self) -> list[nn.Linear]:
        return [m for m in self.net if isinstance(m, nn.Linear)]


def split_indices(
    n: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1), seed: int = 42
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random train/validation/test partition of range(n).

    Returns:
        three sorted index arrays with ``round(n * f)`` members for the first two fractions
        and the rest in the third; each has at least one member.
    """
    n_val = max(1, round(n * fractions[1]))
    n_test = max(1, n - round(n * fractions[0]) - n_val)
    n_train = n - n_val - n_test
    if n_train < 1:
        raise ValueError(f"split_indices: {n} samples are too few to split {fractions}")
    perm = np.random.default_rng(seed).permutation(n)
    return (
        np.sort(perm[:n_train]),
        np.sort(perm[n_train : n_train + n_val]),
        np.sort(perm[n_train + n_val :]),
    )


def fit(
    x: np.ndarray,
    y: np.ndarray,
    *,
    kind: str,
    payload: float = 0.0,
    config: TrainConfig | None = None,
    on_epoch: EpochCallback | None = None,
    meta: dict[str, Any] | None = None,
) -> FitResult:
    """Train one model on paired samples.

    Args:
        x: [N, n_in] inputs: motor angles [N, 3n] (forward) or joint angles [N, 2n]
            (inverse), rad.
        y: [N, n_out] targets, the other of the two.
        kind: ``"forward"`` or ``"inverse"``.
        payload: the dataset's payload, kg (recorded in the model).
        config: training settings (default: the paper's).
        on_epoch: progress callback, see :data:`EpochCallback`.
        meta: extra metadata recorded in the model file (dataset path, seed, ...).

    Returns:
        the best-validation model, its torch twin and its metrics.
    """
    config = config or TrainConfig()
    x, y, n_segments = _check_pairs(x, y, kind)
    t0 = time.perf_counter()
    parts = split_indices(len(x), config.split, config.seed)
    train = parts[0]
    x_mean, x_std = _mean_std(x[train])
    y_mean, y_std = _mean_std(y[train])
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = NormalizedMLP(x.shape[1], y.shape[1], config.hidden, x_mean, x_std, y_mean, y_std)
    xs = torch.as_tensor((x - x_mean) / x_std, dtype=torch.float32)
    ys = torch.as_tensor((y - y_mean) / y_std, dtype=torch.float32)
    history = _train(net.net, xs, ys, parts, config, on_epoch)
    best_epoch = int(np.argmin(history)) + 1
    metrics = _metrics(net, x, y, parts, kind)
    metrics.update(
        best_epoch=best_epoch,
        epochs=config.epochs,
        val_history=history,
        seconds=time.perf_counter() - t0,
    )
    model = _export(net, kind, n_segments, payload, x[train], config, metrics, meta or {})
    return FitResult(model, net, metrics)


def train_models(
    dataset: DatasetLike,
    *,
    epochs: int | None = None,
    config: TrainConfig | None = None,
    on_epoch: Callable[[str, int, float, float], None] | None = None,
    meta: dict[str, Any] | None = None,
) -> TrainedModels:
    """The forward and inverse models of one dataset (motor angles <-> joint angles).

    Args:
        dataset: anything with ``motor_angles`` [N, 3n], ``y`` [N, 2n] (rad) and ``payload``
            (kg), e.g. a ``fcra_sim.datasets.Dataset``.
        epochs: overrides ``config.epochs``.
        config: training settings (default: the paper's).
        on_epoch: progress callback called with (kind, epoch, train RMSE, val RMSE).
        meta: extra metadata recorded in both model files.
    """
    config = config or TrainConfig()
    if epochs is not None:
        config = config.replace(epochs=epochs)
    meta = {**(meta or {}), "dataset_meta": getattr(dataset, "meta", {})}
    results = {}
    for kind, x, y in (
        ("forward", dataset.motor_angles, dataset.y),
        ("inverse", dataset.y, dataset.motor_angles),
    ):
        callback = None if on_epoch is None else _tagged(on_epoch, kind)
        results[kind] = fit(
            x, y, kind=kind, payload=dataset.payload, config=config, on_epoch=callback, meta=meta
        )
    return TrainedModels(**results)


def to_torch(model: MLPModel, dtype: torch.dtype = torch.float64) -> NormalizedMLP:
    """The torch module computing the same function as a numpy model (for checks)."""
    weights, biases, x_mean, x_std, y_mean, y_std = model.params
    norm = {"x_mean": x_mean, "x_std": x_std, "y_mean": y_mean, "y_std": y_std}
    net = NormalizedMLP(model.n_inputs, model.n_outputs, tuple(model.hidden), *norm.values())
    net = net.to(dtype)
    with torch.no_grad():
        for lin, w, b in zip(net.linears(), weights, biases, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        for name, v in norm.items():  # in dtype, not rounded through float32
            setattr(net, name, torch.as_tensor(v, dtype=dtype))
    return net


# -- helpers ---------------------------------------------------------------------------------
def _tagged(on_epoch: Callable[[str, int, float, float], None], kind: str) -> EpochCallback:
    return lambda epoch, train, val: on_epoch(kind, epoch, train, val)


def _check_pairs(x: np.ndarray, y: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray, int]:
    """float64 copies of x and y, and n_segments; errors name the shape or value."""
    if kind not in _UNITS:
        raise ValueError(f"fit: kind must be 'forward' or 'inverse', got {kind!r}")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y):
        raise ValueError(f"fit: x and y must be [N, dim] with the same N, got {x.shape}, {y.shape}")
    n_motors, n_joints = (x.shape[1], y.shape[1]) if kind == "forward" else (y.shape[1], x.shape[1])
    if n_motors % 3 or n_joints != 2 * n_motors // 3 or n_motors == 0:
        raise ValueError(
            f"fit ({kind}): need motor angles [N, 3n] and joint angles [N, 2n], got inputs "
            f"{x.shape} and targets {y.shape}"
        )
    if len(x) < 10:
        raise ValueError(f"fit: need at least 10 samples to split 8:1:1, got {len(x)}")
    for name, a in (("inputs", x), ("targets", y)):
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))
            raise ValueError(f"fit: {name} hold {len(bad)} NaN/inf values, first at {bad[0]}")
    return x, y, n_motors // 3


def _mean_std(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column mean and std, rounded to float32 (what the torch module holds) once for all."""
    std = a.std(axis=0)
    std = np.where(std > _MIN_STD, std, 1.0)
    return _f32(a.mean(axis=0)), _f32(std)


def _f32(a: np.ndarray) -> np.ndarray:
    return a.astype(np.float32).astype(np.float64)


def _rmse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(torch.mean((pred - target) ** 2))


def _train(
    net: nn.Module,
    xs: torch.Tensor,
    ys: torch.Tensor,
    parts: tuple[np.ndarray, np.ndarray, np.ndarray],
    config: TrainConfig,
    on_epoch: EpochCallback | None,
) -> list[float]:
    """Adam on the normalized RMSE; loads the best-validation weights into net at the end.

    Returns:
        the normalized validation RMSE after each epoch.
    """
    train, val = torch.as_tensor(parts[0]), torch.as_tensor(parts[1])
    x_train, y_train, x_val, y_val = xs[train], ys[train], xs[val], ys[val]
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    order = torch.Generator().manual_seed(config.seed)
    best, best_state, history = np.inf, None, []
    for epoch in range(1, config.epochs + 1):
        net.train()
        total = 0.0
        for batch in torch.randperm(len(x_train), generator=order).split(config.batch_size):
            optimizer.zero_grad(set_to_none=True)
            loss = _rmse(net(x_train[batch]), y_train[batch])
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
        net.eval()
        with torch.no_grad():
            val_rmse = _rmse(net(x_val), y_val).item()
        history.append(val_rmse)
        if val_rmse < best:
            best = val_rmse
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if on_epoch is not None:
            on_epoch(epoch, total / len(x_train), val_rmse)
    net.load_state_dict(best_state)
    return history


def _metrics(
    net: NormalizedMLP,
    x: np.ndarray,
    y: np.ndarray,
    parts: tuple[np.ndarray, np.ndarray, np.ndarray],
    kind: str,
) -> dict[str, Any]:
    """RMSE over every output of each split, in degrees (joint outputs) or rad (motor)."""
    scale = np.rad2deg(1.0) if _UNITS[kind] == "deg" else 1.0
    with torch.no_grad():
        pred = net(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    train_mean = y[parts[0]].mean(axis=0)
    out: dict[str, Any] = {"unit": _UNITS[kind]}
    for name, idx in zip(("train", "val", "test"), parts, strict=True):
        out[f"{name}_rmse"] = float(np.sqrt(np.mean((pred[idx] - y[idx]) ** 2)) * scale)
        out[f"n_{name}"] = len(idx)
    out["baseline_test_rmse"] = float(np.sqrt(np.mean((y[parts[2]] - train_mean) ** 2)) * scale)
    return out


def _export(
    net: NormalizedMLP,
    kind: str,
    n_segments: int,
    payload: float,
    x_train: np.ndarray,
    config: TrainConfig,
    metrics: dict[str, Any],
    meta: dict[str, Any],
) -> MLPModel:
    lin = net.linears()
    norm = [getattr(net, k).double().numpy() for k in ("x_mean", "x_std", "y_mean", "y_std")]
    meta = {
        **meta,
        "trained_epochs": config.epochs,
        "config": dataclasses.asdict(config),
        "metrics": metrics,
        "torch_version": torch.__version__,
    }
    return MLPModel(
        [m.weight.detach().numpy().copy() for m in lin],
        [m.bias.detach().numpy().copy() for m in lin],
        *norm,
        kind=kind,
        n_segments=n_segments,
        payload=payload,
        x_min=x_train.min(axis=0),
        x_max=x_train.max(axis=0),
        meta=meta,
    )
