"""MLP forward and inverse models of the arm, run with numpy alone (paper, Sec. IV-E).

The models are trained with PyTorch (``fcra_sim.control.training``) and exported to a ``.npz`` file
that this module reads without torch, so the control loop on the robot PC needs numpy only.

- forward model: motor angles [3n] rad -> joint angles [2n] rad (the plant, for testing);
- inverse model: joint angles [2n] rad -> motor angles [3n] rad (the MPC's u_tar reference).

File format (version 1), one ``.npz`` holding only plain arrays (no pickles):

==================  ==================================================================
``format``          the string ``"fcra-mlp"``
``format_version``  integer, 1
``kind``            ``"forward"`` or ``"inverse"``
``activation``      ``"relu"`` (hidden layers; the output layer is linear)
``n_segments``      n, the arm the model is for
``payload``         the dataset's payload, kg
``n_layers``        L, the number of affine layers (hidden layers + 1)
``W0`` .. ``W{L-1}``  weights, ``W_i`` shaped [out_i, in_i] (PyTorch's layout)
``b0`` .. ``b{L-1}``  biases [out_i]
``x_mean, x_std``   [n_in] input normalization (from the training split)
``y_mean, y_std``   [n_out] output normalization
``x_min, x_max``    [n_in] range of the training inputs
``meta``            a JSON string: training settings and metrics
==================  ==================================================================

The network computes ``y = y_mean + y_std * net((x - x_mean) / x_std)``. On load the
normalization is folded into the first and last layers, so a call is L matrix products.

Precision: the models are trained in float32, and by default they run in float32 here too
(the same arithmetic as torch, and half the memory traffic of float64: the two 256 x 256
layers dominate a call). ``dtype=np.float64`` evaluates the same weights exactly, as torch
does after ``.double()``, at about twice the cost. Inputs and outputs are float64 either way.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

FORMAT = "fcra-mlp"
FORMAT_VERSION = 1
KINDS = ("forward", "inverse")
_REQUIRED = (
    "format", "format_version", "kind", "activation", "n_segments", "payload", "n_layers",
    "x_mean", "x_std", "y_mean", "y_std", "x_min", "x_max", "meta",
)  # fmt: skip


class MLPParams(NamedTuple):
    """The stored (unfolded) parameters: W_i [out_i, in_i], b_i [out_i], normalization."""

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray


class MLPModel:
    """A trained MLP as a numpy callable: ``f(x)`` with x [n_in] or [B, n_in].

    Build one with :meth:`load` (or from arrays, as ``fcra_sim.control.training`` does). A single
    sample runs through buffers preallocated per model, so one model must not be called
    from two threads at once (give each thread its own, e.g. ``model.astype(model.dtype)``).

    Attributes:
        kind: ``"forward"`` (motor angles -> joint angles) or ``"inverse"`` (the reverse).
        n_segments: n of the arm the model is for.
        n_inputs, n_outputs: 3n and 2n (forward) or 2n and 3n (inverse).
        payload: payload of the dataset the model was trained on, kg.
        x_min, x_max: [n_inputs] range of the training inputs (rad).
        meta: training settings and metrics (``trained_epochs``, RMSEs, ...).
        path: the file it was loaded from, or None.
        params: the stored parameters (:class:`MLPParams`, float64), as in the file.
        dtype: the arithmetic of a call, float32 or float64.
    """

    def __init__(
        self,
        weights: list[np.ndarray],
        biases: list[np.ndarray],
        x_mean: np.ndarray,
        x_std: np.ndarray,
        y_mean: np.ndarray,
        y_std: np.ndarray,
        *,
        kind: str,
        n_segments: int,
        payload: float,
        x_min: np.ndarray | None = None,
        x_max: np.ndarray | None = None,
        meta: dict[str, Any] | None = None,
        path: Path | None = None,
        dtype: type[np.floating] = np.float32,
    ):
        """Args: weights W_i [out_i, in_i] and biases b_i [out_i] of the affine layers
        (ReLU between them), the normalization vectors, and what the model is for
        (see the module docstring). x_min / x_max default to -inf / +inf. dtype is the
        arithmetic of a call: float32 (fast, as trained) or float64."""
        where = f"MLPModel({path})" if path else "MLPModel"
        if kind not in KINDS:
            raise ValueError(f"{where}: kind must be one of {KINDS}, got {kind!r}")
        n_motors, n_joints = 3 * int(n_segments), 2 * int(n_segments)
        n_in, n_out = (n_motors, n_joints) if kind == "forward" else (n_joints, n_motors)
        self.kind = kind
        self.n_segments = int(n_segments)
        self.n_inputs, self.n_outputs = n_in, n_out
        self.payload = float(payload)
        self.meta = dict(meta or {})
        self.path = path
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"{where}: dtype must be float32 or float64, got {self.dtype}")
        raw = MLPParams(weights, biases, x_mean, x_std, y_mean, y_std)
        self.params = _check_layers(where, raw, n_in, n_out)
        self.x_min = _vector(where, "x_min", -np.inf if x_min is None else x_min, n_in)
        self.x_max = _vector(where, "x_max", np.inf if x_max is None else x_max, n_in)
        weights, biases = _fold_normalization(self.params)
        layers = [(w.astype(dtype), b.astype(dtype)) for w, b in zip(weights, biases, strict=True)]
        self._x, self._steps = _single_sample_plan(layers)
        # The batch path multiplies [B, in] @ W.T; a C-contiguous W.T is much faster for small B.
        self._batch_layers = [(np.ascontiguousarray(w.T), b) for w, b in layers]

    @property
    def hidden(self) -> list[int]:
        """Widths of the hidden layers."""
        return [len(b) for _, b in self._batch_layers[:-1]]

    def astype(self, dtype: type[np.floating]) -> MLPModel:
        """The same model computing in another precision (float32 or float64)."""
        return MLPModel(
            *self.params, kind=self.kind, n_segments=self.n_segments, payload=self.payload,
            x_min=self.x_min, x_max=self.x_max, meta=self.meta, path=self.path, dtype=dtype,
        )  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"MLPModel({self.kind}, n_segments={self.n_segments}, payload={self.payload:g} kg, "
            f"{self.n_inputs}->{self.n_outputs}, hidden={self.hidden})"
        )

    # -- inference -------------------------------------------------------------------------
    def __call__(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Evaluate the model.

        Args:
            x: [n_inputs] or [B, n_inputs] rad (motor angles for a forward model,
                joint angles for an inverse one).
            out: optional array of the result's shape to write into (no allocation).

        Returns:
            [n_outputs] or [B, n_outputs] rad.

        Raises:
            ValueError: wrong shape (expected vs got) or a non-finite input.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1 and x.shape[0] == self.n_inputs:
            return self._single(x, out)
        if x.ndim == 2 and x.shape[1] == self.n_inputs:
            return self._batch(x, out)
        raise ValueError(
            f"{self!r}: input must have shape ({self.n_inputs},) or (B, {self.n_inputs}), "
            f"got {x.shape}"
        )

    def _single(self, x: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        if not np.isfinite(x).all():
            self._raise_non_finite(x)
        np.copyto(self._x, x)
        for w, h_in, h_out, relu in self._steps:
            np.dot(w, h_in, out=h_out)
            if relu:
                np.maximum(h_out, 0.0, out=h_out)
        h = h_out
        if out is None:
            return h.astype(np.float64)
        out[...] = h
        return out

    def _batch(self, x: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        if not np.isfinite(x).all():
            self._raise_non_finite(x)
        h = x.astype(self.dtype)
        last = len(self._batch_layers) - 1
        for i, (w_t, b) in enumerate(self._batch_layers):
            h = h @ w_t
            h += b
            if i < last:
                np.maximum(h, 0.0, out=h)
        if out is None:
            return h.astype(np.float64)
        out[...] = h
        return out

    def _raise_non_finite(self, x: np.ndarray) -> None:
        bad = np.argwhere(~np.isfinite(x)).tolist()
        raise ValueError(f"{self!r}: non-finite input at index {bad[:5]}")

    # -- file I/O --------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model as a version-1 ``.npz`` file (see the module docstring)."""
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"MLPModel.save: {path}: the file name must end in .npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **self.arrays())
        return path

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the version-1 ``.npz`` file, by name (what :meth:`save` writes; an
        atomic writer can take them instead)."""
        weights, biases, x_mean, x_std, y_mean, y_std = self.params
        arrays: dict[str, Any] = {
            "format": np.str_(FORMAT),
            "format_version": np.int64(FORMAT_VERSION),
            "kind": np.str_(self.kind),
            "activation": np.str_("relu"),
            "n_segments": np.int64(self.n_segments),
            "payload": np.float64(self.payload),
            "n_layers": np.int64(len(weights)),
            "x_mean": x_mean, "x_std": x_std, "y_mean": y_mean, "y_std": y_std,
            "x_min": self.x_min, "x_max": self.x_max,
            "meta": np.str_(json.dumps(self.meta)),
        }  # fmt: skip
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            arrays[f"W{i}"], arrays[f"b{i}"] = w, b
        return arrays

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        n_segments: int | None = None,
        kind: str | None = None,
        allow_untrained: bool = False,
        dtype: type[np.floating] = np.float32,
    ) -> MLPModel:
        """Read a model file written by :meth:`save`.

        Args:
            path: the ``.npz`` file.
            n_segments: if given, the arm size the caller expects; another is an error.
            kind: if given, ``"forward"`` or ``"inverse"``; another is an error.
            allow_untrained: accept a file whose meta says it was trained for 0 epochs.
            dtype: arithmetic of a call, float32 (default) or float64 (see the module).

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a model file, an unknown format version, inconsistent arrays,
                an untrained model, or a model for another arm size or kind.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"MLP model file not found: {path}")
        fields = _read_npz(path)
        version = int(fields["format_version"])
        if version != FORMAT_VERSION:
            raise ValueError(
                f"{path}: MLP model format version {version}; this code reads {FORMAT_VERSION}"
            )
        if str(fields["activation"]) != "relu":
            raise ValueError(f"{path}: unsupported activation {str(fields['activation'])!r}")
        n_layers = int(fields["n_layers"])
        try:
            weights = [fields[f"W{i}"] for i in range(n_layers)]
            biases = [fields[f"b{i}"] for i in range(n_layers)]
        except KeyError as e:
            raise ValueError(f"{path}: n_layers is {n_layers} but layer {e} is missing") from None
        try:
            meta = json.loads(str(fields["meta"]))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: field 'meta' is not valid JSON ({e})") from None
        model = cls(
            weights, biases, fields["x_mean"], fields["x_std"], fields["y_mean"], fields["y_std"],
            kind=str(fields["kind"]), n_segments=int(fields["n_segments"]),
            payload=float(fields["payload"]), x_min=fields["x_min"], x_max=fields["x_max"],
            meta=meta, path=path, dtype=dtype,
        )  # fmt: skip
        model._check_expected(n_segments, kind, allow_untrained)
        return model

    def _check_expected(self, n_segments: int | None, kind: str | None, allow_untrained: bool):
        if n_segments is not None and n_segments != self.n_segments:
            raise ValueError(
                f"{self.path}: model is for an arm of {self.n_segments} segments "
                f"({self.n_inputs} inputs, {self.n_outputs} outputs), expected {n_segments} "
                f"segments"
            )
        if kind is not None and kind != self.kind:
            raise ValueError(f"{self.path}: model is a {self.kind} model, expected {kind}")
        if not allow_untrained and int(self.meta.get("trained_epochs", 0)) < 1:
            raise ValueError(
                f"{self.path}: untrained model (meta trained_epochs="
                f"{self.meta.get('trained_epochs')}); train it with `fcra train`"
            )


def load_models(folder: str | Path, kind: str, *, n_segments: int | None = None) -> list[MLPModel]:
    """Every ``*_<kind>.npz`` model in a folder (as ``fcra train`` writes them), sorted by
    payload, then file name: the order of ``fcra_sim.datasets.load_all`` on the datasets
    they were trained on, so model j belongs to dataset j (the DSA's index).

    Raises:
        FileNotFoundError: no such folder, or no model of that kind in it.
        ValueError: a bad model file (see :meth:`MLPModel.load`).
    """
    if kind not in KINDS:
        raise ValueError(f"load_models: kind must be one of {KINDS}, got {kind!r}")
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"MLP model folder not found: {folder}")
    paths = sorted(folder.glob(f"*_{kind}.npz"))
    if not paths:
        raise FileNotFoundError(f"{folder}: no *_{kind}.npz model files")
    models = [MLPModel.load(p, n_segments=n_segments, kind=kind) for p in paths]
    return sorted(models, key=lambda m: (m.payload, m.path.name))


# -- helpers ---------------------------------------------------------------------------------
def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of a model file, or a ValueError saying why it is not one."""
    try:
        loaded = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not an MLP model file (cannot read it as .npz: {e})") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an MLP model file (a single .npy array, not an .npz)")
    with loaded as z:
        fields = {k: z[k] for k in z.files}
    if str(fields.get("format", "")) != FORMAT:
        raise ValueError(f"{path}: not an MLP model file (no format={FORMAT!r} field)")
    missing = [k for k in _REQUIRED if k not in fields]
    if missing:
        raise ValueError(f"{path}: MLP model file lacks fields {missing}")
    return fields


def _vector(where: str, name: str, value: Any, n: int) -> np.ndarray:
    """A float64 copy of value as an [n] vector (a scalar is repeated)."""
    v = np.asarray(value, dtype=np.float64)
    if v.ndim == 0:
        return np.full(n, float(v))
    if v.shape != (n,):
        raise ValueError(f"{where}: {name} must have shape ({n},), got {v.shape}")
    return v.copy()


def _check_layers(where: str, raw: MLPParams, n_in: int, n_out: int) -> MLPParams:
    """Checked float64 copies of the layers and normalization (as given: any array-likes);
    errors name the field."""
    weights, biases, x_mean, x_std, y_mean, y_std = raw
    if len(weights) == 0 or len(weights) != len(biases):
        raise ValueError(
            f"{where}: need as many weights as biases (>= 1), got {len(weights)}, {len(biases)}"
        )
    ws = [np.array(w, dtype=np.float64) for w in weights]
    bs = [np.array(b, dtype=np.float64) for b in biases]
    width = n_in
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if w.ndim != 2 or w.shape[1] != width:
            raise ValueError(f"{where}: W{i} must have shape (out, {width}), got {w.shape}")
        if b.shape != (w.shape[0],):
            raise ValueError(f"{where}: b{i} must have shape ({w.shape[0]},), got {b.shape}")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise ValueError(f"{where}: W{i} or b{i} holds non-finite values")
        width = w.shape[0]
    if width != n_out:
        raise ValueError(f"{where}: the last layer has {width} outputs, expected {n_out}")
    norm = []
    for name, v, n in (("x_mean", x_mean, n_in), ("x_std", x_std, n_in),
                       ("y_mean", y_mean, n_out), ("y_std", y_std, n_out)):  # fmt: skip
        v = _vector(where, name, v, n)
        if not np.isfinite(v).all() or (name.endswith("std") and not np.all(v > 0)):
            raise ValueError(f"{where}: {name} must be finite (std positive), got {v}")
        norm.append(v)
    return MLPParams(ws, bs, *norm)


def _single_sample_plan(
    layers: list[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]]]:
    """Preallocated buffers for one sample, the bias folded into each product.

    Each layer's input is a buffer [in + 1] whose last entry is held at 1, and its weight
    matrix is [W | b], so a layer is one ``np.dot`` (then ReLU in place) with no allocation.

    Returns:
        the [n_in] view the input is copied into, and per layer (W_aug, input buffer,
        output view, ReLU after it?).
    """
    dtype = layers[0][0].dtype
    buffers = [np.empty(w.shape[1] + 1, dtype) for w, _ in layers]
    for buf in buffers:
        buf[-1] = 1.0
    buffers.append(np.empty(layers[-1][0].shape[0], dtype))
    steps = [
        (
            np.ascontiguousarray(np.column_stack([w, b])),
            buffers[i],
            buffers[i + 1][: w.shape[0]],
            i < len(layers) - 1,
        )
        for i, (w, b) in enumerate(layers)
    ]
    return buffers[0][:-1], steps


def _fold_normalization(raw: MLPParams) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Layers computing y_mean + y_std * net((x - x_mean) / x_std) directly on x and y."""
    weights, biases, x_mean, x_std, y_mean, y_std = raw
    ws = [w.copy() for w in weights]
    bs = [b.copy() for b in biases]
    ws[0] = weights[0] / x_std
    bs[0] = biases[0] - ws[0] @ x_mean
    ws[-1] = ws[-1] * y_std[:, None]
    bs[-1] = bs[-1] * y_std + y_mean
    return [np.ascontiguousarray(w) for w in ws], bs
