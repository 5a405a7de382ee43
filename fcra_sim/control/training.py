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
radians for motor-angle outputs. Training is deterministic for a given seed, device, worker
count and thread count.

Models train together: :func:`fit_many` stacks K networks into one (a batched matrix product
per layer, ``torch.baddbmm`` over [K, batch, width]) and steps them with one Adam. Each model
keeps its own weights, initialisation, loss, validation and best-epoch checkpoint: Adam is
elementwise and the models share no parameter, so this is K independent trainings, with the
same batch order as training each alone (models with the same sample count draw the same
permutations from the same seed). Inputs and outputs of different widths (forward 3n -> 2n,
inverse 2n -> 3n) are zero-padded; padded inputs meet zero weights and padded outputs are
left out of the loss, so their weights get no gradient. :func:`train_all` trains every
dataset's pair at once (the paper's 12 models), on ``device`` (``"cuda"`` when present). On
a CPU, ``workers`` processes share the models (one stacked network each, one torch thread
each), which is what fits the paper's set into a working day on 2 cores.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import itertools
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

try:
    import torch
    from torch import nn
except ModuleNotFoundError as exc:  # the core install has no torch: it is the [train] extra
    raise ModuleNotFoundError(
        "MLP training (fcra_sim.control.training, fcra train) needs torch, which the core "
        "install leaves out: pip install 'fcra-sim[train]'",
        name=exc.name,
    ) from exc

from controllers.mlp import MLPModel
from fcra_sim.parallel import run_jobs

EpochCallback = Callable[[int, float, float], None]
"""Called after each epoch with (epoch from 1, train RMSE, validation RMSE), normalized units."""
ManyCallback = Callable[[int, int, float, float], None]
""":data:`EpochCallback` of :func:`fit_many`, with the model's index in front."""

_UNITS = {"forward": "deg", "inverse": "rad"}  # RMSE unit of each kind's outputs
_MIN_STD = 1e-12  # a (near-)constant column is normalized by 1 instead of its std
_CHUNK = 4096  # rows per evaluation pass: [K, 4096, 256] float32 activations stay in cache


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
            ``n_val``, ``n_test``, ``seconds`` (wall time of the training it was part of:
            the models of one :func:`fit_many` call share it), ``device``.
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


@dataclass(frozen=True)
class FitTask:
    """One model to train: paired samples and what the model file records.

    Attributes:
        x: [N, n_in] inputs: motor angles [N, 3n] (forward) or joint angles [N, 2n]
            (inverse), rad.
        y: [N, n_out] targets, the other of the two.
        kind: ``"forward"`` or ``"inverse"``.
        payload: the dataset's payload, kg (recorded in the model).
        meta: extra metadata recorded in the model file (dataset path, seed, ...).
    """

    x: np.ndarray
    y: np.ndarray
    kind: str
    payload: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)


def fit(
    x: np.ndarray,
    y: np.ndarray,
    *,
    kind: str,
    payload: float = 0.0,
    config: TrainConfig | None = None,
    on_epoch: EpochCallback | None = None,
    meta: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
) -> FitResult:
    """Train one model on paired samples (:func:`fit_many` with one task).

    Args:
        x, y, kind, payload, meta: see :class:`FitTask`.
        config: training settings (default: the paper's).
        on_epoch: progress callback, see :data:`EpochCallback`.
        device: where to train (``"cpu"``, ``"cuda"``...).

    Returns:
        the best-validation model, its torch twin and its metrics.
    """
    callback = None
    if on_epoch is not None:

        def callback(model: int, epoch: int, train: float, val: float) -> None:
            on_epoch(epoch, train, val)

    task = FitTask(x, y, kind, payload, meta or {})
    return fit_many([task], config=config, on_epoch=callback, device=device)[0]


def fit_many(
    tasks: list[FitTask],
    *,
    config: TrainConfig | None = None,
    on_epoch: ManyCallback | None = None,
    device: str | torch.device = "cpu",
    workers: int = 1,
) -> list[FitResult]:
    """Train every task's model together (one stacked network per sample count, see the
    module docstring); each as :func:`fit` would alone, up to float rounding.

    Args:
        tasks: the models to train.
        config: training settings of every model (default: the paper's).
        on_epoch: called after each epoch of each model with (task index, epoch, train
            RMSE, validation RMSE), normalized units.
        device: where to train.
        workers: on a CPU, processes that train at once: the models of each sample count
            are split into up to ``workers`` stacked networks, each trained in its own
            spawned process on one torch thread (``fcra_sim.parallel.run_jobs``). On 2 cores
            that is 1.6-1.9x faster per epoch than one process on 2 threads: no thread
            barrier per small operation, and subnormals flushed in every computing thread
            (:func:`_no_subnormals` acts on the calling thread only). 1: everything in this
            process, on torch's threads as set. Ignored on a GPU (one process).

    Returns:
        one result per task, in order.
    """
    config = config or TrainConfig()
    checked = [_check_pairs(t.x, t.y, t.kind) for t in tasks]  # named errors before any start
    if workers < 1:
        raise ValueError(f"fit_many: workers must be >= 1, got {workers}")
    spread = workers if torch.device(device).type == "cpu" else 1
    parts = _split(checked, spread)
    own_process = min(spread, len(parts)) > 1  # else run_jobs runs them here, in turn
    shares = [
        _Share(
            members,
            [checked[i] for i in members],
            [tasks[i] for i in members],
            config,
            str(device),
            own_process,
        )
        for members in parts
    ]
    progress = None if on_epoch is None else functools.partial(_report_epoch, on_epoch)
    results: list[FitResult | None] = [None] * len(tasks)
    for share, fitted in run_jobs(_fit_share, shares, workers=spread, progress=progress):
        for i, result in zip(share.members, fitted, strict=True):
            results[i] = result
    return results  # type: ignore[return-value]


def _split(checked: list[tuple[np.ndarray, np.ndarray, int]], parts: int) -> list[list[int]]:
    """Task indices grouped by sample count (one stacked network needs one split), each group
    cut into up to ``parts`` consecutive shares of near-equal size."""
    groups: dict[int, list[int]] = {}
    for i, (x, _, _) in enumerate(checked):
        groups.setdefault(len(x), []).append(i)
    return [
        share.tolist()
        for members in groups.values()
        for share in np.array_split(np.array(members), min(parts, len(members)))
    ]


@dataclass(frozen=True)
class _Share:
    """Some models of one sample count, trained as one stacked network (a job of
    :func:`fit_many`); ``members`` are their task indices."""

    members: list[int]
    pairs: list[tuple[np.ndarray, np.ndarray, int]]  # checked (x, y, n_segments) of each
    tasks: list[FitTask]  # kind, payload and meta of each
    config: TrainConfig
    device: str
    own_process: bool  # in a worker of its own: torch on one thread


def _report_epoch(on_epoch: ManyCallback, event: tuple[int, int, float, float]) -> None:
    on_epoch(*event)


def _fit_share(share: _Share, progress: Callable[[Any], None] | None = None) -> list[FitResult]:
    """Train one share's models together; ``progress`` gets (task index, epoch, train RMSE,
    validation RMSE) after each epoch of each model."""
    if share.own_process:
        torch.set_num_threads(1)
    config = share.config
    t0 = time.perf_counter()
    group = _Group(share.pairs, config, torch.device(share.device))
    callback = None
    if progress is not None:

        def callback(k: int, epoch: int, train: float, val: float) -> None:
            progress((share.members[k], epoch, train, val))

    histories = group.train(callback)
    seconds = time.perf_counter() - t0
    results = []
    for k, (task, (x, y, n_segments)) in enumerate(zip(share.tasks, share.pairs, strict=True)):
        net = group.network(k)
        metrics = _metrics(net, x, y, group.parts, task.kind)
        metrics.update(
            best_epoch=int(np.argmin(histories[k])) + 1,
            epochs=config.epochs,
            val_history=histories[k],
            seconds=seconds,
            device=share.device,
        )
        train = group.parts[0]
        model = _export(
            net, task.kind, n_segments, task.payload, x[train], config, metrics, task.meta
        )
        results.append(FitResult(model, net, metrics))
    return results


def train_models(
    dataset: DatasetLike,
    *,
    epochs: int | None = None,
    config: TrainConfig | None = None,
    on_epoch: Callable[[str, int, float, float], None] | None = None,
    meta: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
) -> TrainedModels:
    """The forward and inverse models of one dataset (motor angles <-> joint angles).

    Args:
        dataset: anything with ``motor_angles`` [N, 3n], ``y`` [N, 2n] (rad) and ``payload``
            (kg), e.g. a ``fcra_sim.datasets.Dataset``.
        epochs: overrides ``config.epochs``.
        config: training settings (default: the paper's).
        on_epoch: progress callback called with (kind, epoch, train RMSE, val RMSE).
        meta: extra metadata recorded in both model files.
        device: where to train.
    """
    config = config or TrainConfig()
    if epochs is not None:
        config = config.replace(epochs=epochs)
    callback = None
    if on_epoch is not None:

        def callback(model: int, epoch: int, train: float, val: float) -> None:
            on_epoch(("forward", "inverse")[model], epoch, train, val)

    (pair,) = train_all([dataset], config=config, on_epoch=callback, metas=[meta], device=device)
    return pair


def train_all(
    datasets: Sequence[DatasetLike],
    *,
    config: TrainConfig | None = None,
    on_epoch: ManyCallback | None = None,
    metas: Sequence[dict[str, Any] | None] | None = None,
    device: str | torch.device = "cpu",
    workers: int = 1,
) -> list[TrainedModels]:
    """The forward and inverse models of every dataset, all trained together.

    Args:
        datasets: as :func:`train_models` takes.
        config: training settings of every model (default: the paper's).
        on_epoch: called with (model index, epoch, train RMSE, val RMSE); model ``2 d`` is
            dataset d's forward model, ``2 d + 1`` its inverse.
        metas: extra metadata per dataset, recorded in both its model files.
        device: where to train.
        workers: processes on a CPU (see :func:`fit_many`; ``fcra train`` uses one per core).
    """
    metas = list(metas) if metas is not None else [None] * len(datasets)
    if len(metas) != len(datasets):
        raise ValueError(f"train_all: {len(metas)} metas for {len(datasets)} datasets")
    tasks = []
    for ds, meta in zip(datasets, metas, strict=True):
        meta = {**(meta or {}), "dataset_meta": getattr(ds, "meta", {})}
        tasks += [
            FitTask(ds.motor_angles, ds.y, "forward", ds.payload, meta),
            FitTask(ds.y, ds.motor_angles, "inverse", ds.payload, meta),
        ]
    fitted = fit_many(tasks, config=config, on_epoch=on_epoch, device=device, workers=workers)
    return [TrainedModels(fitted[2 * d], fitted[2 * d + 1]) for d in range(len(datasets))]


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


@contextlib.contextmanager
def _no_subnormals() -> Iterator[None]:
    """Flush subnormal floats to zero on the CPU inside the block (off again after it).

    Adam's first moment of a weight whose gradient is zero (a unit that ReLU has switched
    off) decays by 0.9 per step and so crosses float32's subnormal range (below 1.2e-38),
    where x86 arithmetic takes a slow path: after one epoch of a paper-size model up to 13 %
    of a hidden layer's moments are subnormal. Values that small change no output a float32
    model can show.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class _Group:
    """K same-size models as one stacked network on ``device``: layer i holds weights
    [K, a_i, b_i] (``x @ W``) and biases [K, 1, b_i]; inputs and outputs zero-padded to the
    widest model."""

    def __init__(
        self,
        pairs: list[tuple[np.ndarray, np.ndarray, int]],
        config: TrainConfig,
        device: torch.device,
    ):
        self.config, self.device = config, device
        n = len(pairs[0][0])
        self.parts = split_indices(n, config.split, config.seed)
        self.nets: list[NormalizedMLP] = []
        for x, y, _ in pairs:
            x_mean, x_std = _mean_std(x[self.parts[0]])
            y_mean, y_std = _mean_std(y[self.parts[0]])
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(config.seed)  # each model's init as if trained alone
                self.nets.append(
                    NormalizedMLP(
                        x.shape[1], y.shape[1], config.hidden, x_mean, x_std, y_mean, y_std
                    )
                )
        self.n_in = [x.shape[1] for x, _, _ in pairs]
        self.n_out = [y.shape[1] for _, y, _ in pairs]
        widths = [max(self.n_in), *config.hidden, max(self.n_out)]
        k = len(pairs)
        self.weights = [torch.zeros(k, a, b) for a, b in itertools.pairwise(widths)]
        self.biases = [torch.zeros(k, 1, b) for b in widths[1:]]
        with torch.no_grad():
            for j, net in enumerate(self.nets):
                for w, b, lin in zip(self.weights, self.biases, net.linears(), strict=True):
                    w[j, : lin.in_features, : lin.out_features] = lin.weight.T
                    b[j, 0, : lin.out_features] = lin.bias
        self.weights = [w.to(device).requires_grad_() for w in self.weights]
        self.biases = [b.to(device).requires_grad_() for b in self.biases]
        xs = torch.zeros(k, n, widths[0])
        ys = torch.zeros(k, n, widths[-1])
        for j, (net, (x, y, _)) in enumerate(zip(self.nets, pairs, strict=True)):
            xs[j, :, : x.shape[1]] = torch.as_tensor(
                (x - net.x_mean.double().numpy()) / net.x_std.double().numpy()
            )
            ys[j, :, : y.shape[1]] = torch.as_tensor(
                (y - net.y_mean.double().numpy()) / net.y_std.double().numpy()
            )
        self.xs, self.ys = xs.to(device), ys.to(device)
        self.mask = torch.zeros(k, 1, widths[-1])
        for j, m in enumerate(self.n_out):
            self.mask[j, 0, :m] = 1.0
        self.mask = self.mask.to(device)
        self.n_outputs = torch.as_tensor(self.n_out, dtype=torch.float32, device=device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[K, B, in] normalized inputs -> [K, B, out] normalized outputs."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def rmse(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """[K] RMSE of each model over its own outputs (normalized units)."""
        return torch.sqrt(self._squared_error(x, y) / (x.shape[1] * self.n_outputs))

    def _squared_error(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """[K] sum of the squared errors of each model over its own outputs."""
        err = (self.forward(x) - y) * self.mask
        return err.square().sum(dim=(1, 2))

    def evaluate(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """:meth:`rmse` without gradients, in chunks of :data:`_CHUNK` samples (the same
        value up to float rounding, without [K, N, 256] activations in memory)."""
        with torch.no_grad():
            total = sum(
                self._squared_error(xc, yc)
                for xc, yc in zip(x.split(_CHUNK, dim=1), y.split(_CHUNK, dim=1), strict=True)
            )
        return torch.sqrt(total / (x.shape[1] * self.n_outputs))

    def train(self, on_epoch: ManyCallback | None) -> list[list[float]]:
        """Adam on each model's normalized RMSE; keeps each model's best-validation weights.

        Subnormal floats (below 1.2e-38) are flushed to zero meanwhile (:func:`_no_subnormals`).

        Returns:
            [K] lists of the normalized validation RMSE after each epoch.
        """
        with _no_subnormals():
            return self._train(on_epoch)

    def _train(self, on_epoch: ManyCallback | None) -> list[list[float]]:
        config = self.config
        train = torch.as_tensor(self.parts[0], device=self.device)
        val = torch.as_tensor(self.parts[1], device=self.device)
        x_train, y_train = self.xs[:, train], self.ys[:, train]
        x_val, y_val = self.xs[:, val], self.ys[:, val]
        params = self.weights + self.biases
        # the fused kernel: the same Adam update in one pass over the stacked parameters
        optimizer = torch.optim.Adam(params, lr=config.lr, fused=True)
        order = torch.Generator().manual_seed(config.seed)
        k = len(self.nets)
        best_val = torch.full((k,), np.inf, device=self.device)
        best = [p.detach().clone() for p in params]
        histories: list[list[float]] = [[] for _ in range(k)]
        n_train = x_train.shape[1]
        for epoch in range(1, config.epochs + 1):
            total = torch.zeros(k, device=self.device)
            perm = torch.randperm(n_train, generator=order).to(self.device)
            # one gather per epoch; the batches are then slices of it, in the same order
            x_epoch, y_epoch = x_train[:, perm], y_train[:, perm]
            for xb, yb in zip(
                x_epoch.split(config.batch_size, dim=1),
                y_epoch.split(config.batch_size, dim=1),
                strict=True,
            ):
                optimizer.zero_grad(set_to_none=True)
                losses = self.rmse(xb, yb)
                losses.sum().backward()  # the models share nothing: each gets its own gradient
                optimizer.step()
                total += losses.detach() * xb.shape[1]
            val_rmse = self.evaluate(x_val, y_val)
            with torch.no_grad():
                improved = val_rmse < best_val
                best_val = torch.where(improved, val_rmse, best_val)
                for kept, p in zip(best, params, strict=True):
                    kept.copy_(torch.where(improved[:, None, None], p, kept))
            train_rmse = (total / n_train).tolist()
            for j, v in enumerate(val_rmse.tolist()):
                histories[j].append(v)
                if on_epoch is not None:
                    on_epoch(j, epoch, train_rmse[j], v)
        with torch.no_grad():
            for p, kept in zip(params, best, strict=True):
                p.copy_(kept)
        return histories

    def network(self, j: int) -> NormalizedMLP:
        """Model j's best weights in its own (unpadded, CPU) :class:`NormalizedMLP`."""
        net = self.nets[j]
        with torch.no_grad():
            for w, b, lin in zip(self.weights, self.biases, net.linears(), strict=True):
                lin.weight.copy_(w[j, : lin.in_features, : lin.out_features].T.cpu())
                lin.bias.copy_(b[j, 0, : lin.out_features].cpu())
        return net.eval()


def _metrics(
    net: NormalizedMLP,
    x: np.ndarray,
    y: np.ndarray,
    parts: tuple[np.ndarray, np.ndarray, np.ndarray],
    kind: str,
) -> dict[str, Any]:
    """RMSE over every output of each split, in degrees (joint outputs) or rad (motor)."""
    scale = np.rad2deg(1.0) if _UNITS[kind] == "deg" else 1.0
    inputs = torch.as_tensor(x, dtype=torch.float32)
    with torch.no_grad():
        pred = torch.cat([net(c) for c in inputs.split(_CHUNK)]).double().numpy()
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
