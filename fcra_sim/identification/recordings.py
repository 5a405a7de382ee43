"""Recordings of an arm for identification: checked on the way in, split into fitted and
held-out segments.

A recording is a dataset in the ``fcra collect`` format (:class:`~fcra_sim.datasets.Dataset`)
with a name (its file). :func:`load_recordings` reads files or folders and
:func:`check_recording` refuses, naming the recording and the problem, what a replay of the
twin cannot use: wrong shapes for the twin, NaN, a control period or a clock that is not the
twin's, too few samples, commands that are not persistently exciting.

:func:`split` chooses what is fitted and what is held out (:class:`Segment`):

* ``holdout_files``: those recordings are held out whole, the others fitted whole;
* otherwise, when some payload has several recordings, the last (by name) of each such
  payload is held out whole;
* otherwise (one recording per payload), with three recordings or more, the recording of the
  middle payload is held out whole: the held-out error is then that of a payload the fit
  has not seen;
* otherwise (one or two recordings) the last ``holdout`` of every recording is held out,
  scored on the same continuous replay, and the rule says that it is not an independent
  recording.

Every replay starts where its recording starts: the arm's state mid-recording (cable
tensions against friction, motion) is not known, and a replay started from rest at a
mid-recording pose is off by degrees (measured on the stand-in arm, 3-4 deg at the start,
0.5-0.8 deg after 2-20 s, against 0.02 deg for the continuous replay of the same twin).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.hankel import persistency_rank
from fcra_sim.config import ArmConfig
from fcra_sim.datasets import dataset as datasets
from fcra_sim.datasets.dataset import Dataset, DatasetError

MIN_SAMPLES = 200
"""Fewest samples a fitted segment may have (4 s at 50 Hz)."""
PE_ORDER = 2
"""Order of the persistency check: the commands must excite every motor independently over
two periods (rank of ``H_2(u)`` equal to ``2 m``)."""
DT_TOLERANCE = 1e-3
"""Largest relative deviation of a sample interval from the control period."""


class RecordingError(ValueError):
    """A recording that a fit cannot use; the message names it and the problem."""


@dataclass(frozen=True)
class Recording:
    """A named dataset (``name``: its file, or a label for one made in memory)."""

    name: str
    data: Dataset


@dataclass(frozen=True)
class Segment:
    """Recording ``index`` replayed from its start to ``stop``, scored on
    ``scored_from:stop``."""

    index: int
    stop: int
    scored_from: int

    @property
    def scored(self) -> slice:
        return slice(self.scored_from, self.stop)


def load_recordings(paths: Sequence[Path | str]) -> list[Recording]:
    """The datasets in ``paths`` (files, or folders of ``*.npz``), in the order given (a
    folder's files sorted by name).

    Raises:
        RecordingError: a path that does not exist, a folder without datasets, or a file
            that is not a readable dataset (the message starts with the file).
    """
    files: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            found = sorted(path.glob("*.npz"))
            if not found:
                raise RecordingError(f"{path}: no datasets (*.npz) in this folder")
            files.extend(found)
        elif path.exists():
            files.append(path)
        else:
            raise RecordingError(f"{path}: no such file or folder")
    out = []
    for f in files:
        try:
            out.append(Recording(str(f), datasets.load(f)))
        except DatasetError as err:
            raise RecordingError(str(err)) from None
    return out


def check_recording(rec: Recording, cfg: ArmConfig) -> None:
    """Refuse a recording the twin of ``cfg`` cannot replay.

    Raises:
        RecordingError: naming ``rec.name`` and the problem.
    """
    ds, problems = rec.data, []
    if ds.u.shape[1] != cfg.n_motors or ds.y.shape[1] != cfg.n_joints:
        problems.append(
            f"{ds.u.shape[1]} motors / {ds.y.shape[1]} joints, the twin has {cfg.n_motors} / "
            f"{cfg.n_joints} (n_segments = {cfg.n_segments})"
        )
    if abs(ds.dt - cfg.control_dt) > DT_TOLERANCE * cfg.control_dt:
        problems.append(f"control period {ds.dt} s, the twin's is {cfg.control_dt} s")
    if ds.n_samples > 1:
        steps = np.diff(ds.time)
        bad = np.flatnonzero(np.abs(steps - ds.dt) > DT_TOLERANCE * ds.dt)
        if bad.size:
            k = int(bad[0])
            problems.append(
                f"time is not uniform: time[{k + 1}] - time[{k}] = {steps[k]:.6g} s, not the "
                f"control period {ds.dt} s ({bad.size} such intervals)"
            )
    if not 0.0 <= ds.payload <= cfg.payload_max:
        problems.append(f"payload {ds.payload:g} kg is outside [0, {cfg.payload_max:g}] kg")
    if ds.n_samples < MIN_SAMPLES:
        problems.append(f"too short: {ds.n_samples} samples, at least {MIN_SAMPLES} needed")
    if not problems:
        rank = persistency_rank(ds.u, PE_ORDER)
        if rank < PE_ORDER * ds.n_motors:
            problems.append(
                f"not persistently exciting: rank H_{PE_ORDER}(u) = {rank}, needed "
                f"{PE_ORDER * ds.n_motors} (a motor not commanded, or commands that move "
                "motors only together)"
            )
    if problems:
        raise RecordingError(f"{rec.name}: " + "; ".join(problems))


def split(
    recordings: Sequence[Recording],
    holdout: float = 0.25,
    holdout_files: Sequence[str] = (),
) -> tuple[list[Segment], list[Segment], str]:
    """The fitted and held-out segments (module docstring) and a sentence saying which.

    Args:
        recordings: the recordings, checked.
        holdout: the fraction of every recording held out at its end where no recording can
            be held out whole (0 to 0.9; 0: nothing held out then).
        holdout_files: names (or file names, or stems) of recordings held out whole.

    Raises:
        RecordingError: a ``holdout_files`` name matching no recording, every recording held
            out, or a held-out fraction that leaves too few samples to fit.
    """
    if not 0.0 <= holdout <= 0.9:
        raise RecordingError(f"holdout must be in [0, 0.9], got {holdout}")
    names = [r.name for r in recordings]
    held: set[int] = set()
    for wanted in holdout_files:
        hits = [i for i, n in enumerate(names) if wanted in (n, Path(n).name, Path(n).stem)]
        if not hits:
            raise RecordingError(f"--holdout-files: {wanted!r} is none of the recordings {names}")
        held.update(hits)
    by_payload: dict[float, list[int]] = {}
    for i, r in enumerate(recordings):
        by_payload.setdefault(r.data.payload, []).append(i)
    if holdout_files:
        rule = "held out whole (--holdout-files)"
    elif any(len(idx) > 1 for idx in by_payload.values()):
        held = {max(idx, key=lambda i: names[i]) for idx in by_payload.values() if len(idx) > 1}
        rule = "held out whole: the last recording (by name) of each payload with several"
    elif len(recordings) >= 3:
        middle = sorted(by_payload)[(len(by_payload) - 1) // 2]
        held = set(by_payload[middle])
        rule = (
            f"held out whole: the recording of the middle payload ({middle:g} kg; one "
            "recording per payload, so a payload the fit has not seen)"
        )
    else:
        rule = (
            f"held out: the last {holdout:.0%} of each recording, scored on the same "
            "continuous replay (fewer than 3 recordings, one per payload: NOT an "
            "independent recording; record another per payload for that)"
        )
    if held:
        rule += f": {', '.join(names[i] for i in sorted(held))}"
    if len(held) == len(recordings):
        raise RecordingError("every recording is held out: nothing is left to fit")
    fitted, scored = [], []
    for i, rec in enumerate(recordings):
        n = rec.data.n_samples
        if i in held:
            scored.append(Segment(i, n, 0))
            continue
        cut = round(n * (1.0 - holdout)) if not held and holdout > 0 else n
        if cut < MIN_SAMPLES:
            raise RecordingError(
                f"{rec.name}: holdout {holdout} leaves {cut} samples to fit, at least "
                f"{MIN_SAMPLES} needed"
            )
        fitted.append(Segment(i, cut, 0))
        if cut < n:
            scored.append(Segment(i, n, cut))
    return fitted, scored, rule
