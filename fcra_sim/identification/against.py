"""The twin side by side with recordings of an arm (``fcra twin-report --against DIR``).

Every recording's commands are replayed open loop on the twin of an arm file
(:func:`fcra_sim.identification.replay.replay`, from rest at home, its encoder offsets added),
and the twin's angles are compared with the recorded ones four ways, each computed the same on
both (:func:`compare_recording`):

* **replay error**: RMS and mean absolute joint-angle difference per joint, deg, and the
  motor-angle RMS difference, rad; over recordings, per payload (:func:`by_payload`);
* **step response** (:func:`step_response`): the commands mapped to joint rates through the
  arm's kinematic map (``v = M^+ u``, :func:`~fcra_sim.twin.model.motor_joint_map`), a
  least-squares FIR model (:data:`FIR_S` s) from ``v`` to the measured joint rates, and its
  step response per joint (joint rate per commanded joint rate): its final value is the
  joint's gain (drive gains, cable stretch), the time it takes to reach 63 % the lag and delay;
* **quasi-static hysteresis** (:func:`hysteresis_width`): the joint angle against the angle the
  motor angles imply (``M^+ theta``), at the slowest :data:`SLOW_FRACTION` of the samples;
  the width of the loop is the difference of the median gap when that angle rises and when it
  falls, deg (friction, backlash, cable stretch under friction);
* **frequency response** (:func:`frequency_response`): from the commanded joint rate to the
  joint angle, ``H = P_vy / P_vv`` (``scipy.signal.csd`` / ``welch``, segments linearly detrended:
  the angle of a rate-driven joint wanders), gain in dB and phase in deg at
  :data:`FREQUENCIES_HZ`, with the coherence of the recording.

:func:`report` writes ``against.json`` and one figure per recording plus a summary figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from fcra_sim import storage
from fcra_sim.config import ArmConfig
from fcra_sim.identification.recordings import Recording, Segment, check_recording
from fcra_sim.identification.replay import offsets, replay
from fcra_sim.twin.model import motor_joint_map

FIR_S = 0.5
"""Length of the FIR model of the step response, s."""
SLOW_FRACTION = 0.5
"""Share of the samples (the slowest, by implied joint speed) the hysteresis loop is read on."""
SMOOTH_S = 0.2
"""Moving-average window of the implied joint speed that tells rising from falling, s."""
NPERSEG_S = 5.12
"""Welch segment length of the frequency response, s (0.2 Hz resolution at 50 Hz)."""
FREQUENCIES_HZ = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""Where the frequency response is reported."""


def joint_rates(u: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """[N, 2n] the joint rates (rad/s) the motor commands ``u`` [N, 3n] ask for, ``M^+ u``."""
    return u @ np.linalg.pinv(motor_joint_map(cfg)).T


def implied_joint_angles(theta: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """[N, 2n] the joint angles (rad) the motor angles ``theta`` [N, 3n] imply, ``M^+ theta``."""
    return theta @ np.linalg.pinv(motor_joint_map(cfg)).T


def step_response(u: np.ndarray, y: np.ndarray, dt: float, cfg: ArmConfig) -> np.ndarray:
    """[L, 2n] each joint's step response (joint rate per commanded joint rate, L = FIR_S / dt
    samples): a least-squares FIR model from the commanded joint rates ``M^+ u[t - k]``
    (k = 0..L-1) to the measured joint rate ``(y[t + 1] - y[t]) / dt``, summed."""
    v = joint_rates(u, cfg)
    rate = np.diff(y, axis=0) / dt  # rate[t] follows u[t]
    L = max(1, round(FIR_S / dt))
    n, c = len(rate), v.shape[1]
    if n <= 4 * L * c:
        raise ValueError(f"step_response: {n} samples are too few for a {L}-tap FIR of {c} inputs")
    X = np.hstack([v[L - 1 - k : n - k] for k in range(L)])  # rows t = L-1..n-1
    coef, *_ = np.linalg.lstsq(X, rate[L - 1 : n], rcond=None)
    taps = coef.reshape(L, c, c)  # [k, input, output]
    diagonal = np.einsum("kjj->kj", taps)
    return np.cumsum(diagonal, axis=0)


def rise_time(step: np.ndarray, dt: float) -> np.ndarray:
    """[2n] time at which each step response first reaches 63 % of its final value, s."""
    final = step[-1]
    reached = np.abs(step) >= 0.63 * np.abs(final)
    return (np.argmax(reached, axis=0) + 1) * dt


def hysteresis_width(
    y: np.ndarray, theta: np.ndarray, dt: float, cfg: ArmConfig
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """[2n] quasi-static loop width per joint, deg (module docstring), and the loop's points
    (``implied_deg``, ``joint_deg``, ``rising``: [N, 2n] each) on the slow samples."""
    implied = implied_joint_angles(theta, cfg)
    w = max(1, round(SMOOTH_S / dt))
    kernel = np.ones(w) / w
    speed = np.stack(
        [np.convolve(np.gradient(x, dt), kernel, mode="same") for x in implied.T], axis=1
    )
    gap = y - implied
    widths = np.empty(y.shape[1])
    slow = np.abs(speed) <= np.quantile(np.abs(speed), SLOW_FRACTION, axis=0)
    for j in range(y.shape[1]):
        up = slow[:, j] & (speed[:, j] > 0)
        down = slow[:, j] & (speed[:, j] < 0)
        both = up.any() and down.any()
        widths[j] = abs(np.median(gap[up, j]) - np.median(gap[down, j])) if both else np.nan
    loop = {
        "implied_deg": np.rad2deg(implied),
        "joint_deg": np.rad2deg(y),
        "rising": speed > 0,
        "slow": slow,
    }
    return np.rad2deg(widths), loop


def frequency_response(
    u: np.ndarray, y: np.ndarray, dt: float, cfg: ArmConfig
) -> dict[str, np.ndarray]:
    """``H = P_vy / P_vv`` per joint from the commanded joint rate ``v`` to the joint angle:
    ``freq_hz`` [F], ``gain_db`` and ``phase_deg`` [F, 2n] (rad per rad/s), ``coherence``
    [F, 2n]."""
    v = joint_rates(u, cfg)
    nperseg = min(len(v), round(NPERSEG_S / dt))
    options = {"fs": 1.0 / dt, "nperseg": nperseg, "detrend": "linear", "axis": 0}
    f, pvv = signal.welch(v, **options)
    _, pvy = signal.csd(v, y, **options)
    _, coh = signal.coherence(v, y, **options)
    h = pvy / np.where(pvv > 0, pvv, np.nan)
    return {
        "freq_hz": f,
        "gain_db": 20 * np.log10(np.abs(h)),
        # unwrapped from the first bin above DC (the phase at DC is not defined)
        "phase_deg": np.vstack(
            [np.full((1, h.shape[1]), np.nan), np.rad2deg(np.unwrap(np.angle(h[1:]), axis=0))]
        ),
        "coherence": coh,
    }


def _json(values: np.ndarray, decimals: int) -> list:
    """``values`` rounded as nested lists, None where a value is not finite (JSON has no NaN)."""
    rounded = np.round(values, decimals).astype(object)
    rounded[~np.isfinite(values)] = None
    return rounded.tolist()


def _at(freq: np.ndarray, values: np.ndarray) -> list[list[float | None]]:
    """Rows of ``values`` [F, c] at :data:`FREQUENCIES_HZ` (nearest bins), rounded."""
    rows = [int(np.argmin(np.abs(freq - f))) for f in FREQUENCIES_HZ]
    return _json(values[rows], 3)


def _side(u: np.ndarray, y: np.ndarray, theta: np.ndarray, dt: float, cfg: ArmConfig):
    """The step, hysteresis and frequency numbers of one side (arm or twin) and their series."""
    step = step_response(u, y, dt, cfg)
    width, loop = hysteresis_width(y, theta, dt, cfg)
    fr = frequency_response(u, y, dt, cfg)
    numbers = {
        "step_final": _json(step[-1], 4),
        "step_rise_s": _json(rise_time(step, dt), 3),
        "hysteresis_width_deg": _json(width, 4),
        "gain_db": _at(fr["freq_hz"], fr["gain_db"]),
        "phase_deg": _at(fr["freq_hz"], fr["phase_deg"]),
        "coherence": _at(fr["freq_hz"], fr["coherence"]),
    }
    return numbers, {"step": step, "loop": loop, "frequency": fr}


def compare_recording(rec: Recording, cfg: ArmConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """The twin of ``cfg`` against one recording: numbers (JSON-ready) and series (plots).

    Raises:
        RecordingError: a recording the twin cannot replay (its name and the problem).
    """
    check_recording(rec, cfg)
    ds = rec.data
    y_twin, theta_twin = replay(cfg, ds, Segment(0, ds.n_samples, 0))
    y_twin = y_twin + offsets(cfg)
    err = np.rad2deg(y_twin - ds.y)
    arm_numbers, arm_series = _side(ds.u, ds.y, ds.motor_angles, ds.dt, cfg)
    twin_numbers, twin_series = _side(ds.u, y_twin, theta_twin, ds.dt, cfg)
    numbers = {
        "name": rec.name,
        "payload_kg": ds.payload,
        "samples": ds.n_samples,
        "replay": {
            "rmse_deg": float(np.sqrt(np.mean(err**2))),
            "mae_deg": float(np.mean(np.abs(err))),
            "rmse_deg_per_joint": np.round(np.sqrt(np.mean(err**2, axis=0)), 4).tolist(),
            "motor_rmse_rad": float(np.sqrt(np.mean((theta_twin - ds.motor_angles) ** 2))),
        },
        "arm": arm_numbers,
        "twin": twin_numbers,
    }
    series = {
        "time": ds.time - ds.time[0],
        "y_arm": ds.y,
        "y_twin": y_twin,
        "arm": arm_series,
        "twin": twin_series,
        "dt": ds.dt,
    }
    return numbers, series


def by_payload(recordings: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Replay error per payload (kg as text): RMS over its recordings' samples, per joint too."""
    out: dict[str, dict[str, Any]] = {}
    for payload in sorted({r["payload_kg"] for r in recordings}):
        group = [r for r in recordings if r["payload_kg"] == payload]
        n = np.array([r["samples"] for r in group], dtype=float)
        per_joint = np.array([r["replay"]["rmse_deg_per_joint"] for r in group])
        pooled = np.sqrt((n[:, None] * per_joint**2).sum(axis=0) / n.sum())
        out[f"{payload:g}"] = {
            "recordings": [r["name"] for r in group],
            "rmse_deg": float(np.sqrt(np.mean(pooled**2))),
            "rmse_deg_per_joint": np.round(pooled, 4).tolist(),
        }
    return out


def report(
    recordings: Sequence[Recording], cfg: ArmConfig, out: Path, twin: str = "ArmConfig()"
) -> dict[str, Any]:
    """Compare the twin with every recording; write ``out/against.json``,
    ``out/against_<stem>.png`` per recording and ``out/against.png``; return the numbers.

    Args:
        twin: how the twin was named (the arm file), recorded in the JSON.
    """
    results = [compare_recording(rec, cfg) for rec in recordings]
    numbers = {
        "twin": twin,
        "frequencies_hz": list(FREQUENCIES_HZ),
        "recordings": [n for n, _ in results],
        "by_payload": by_payload([n for n, _ in results]),
    }
    out.mkdir(parents=True, exist_ok=True)
    storage.write_json(out / "against.json", numbers)
    for (n, series), rec in zip(results, recordings, strict=True):
        _plot_recording(n, series, out / f"against_{Path(rec.name).stem}.png")
    _plot_summary(numbers, out / "against.png")
    return numbers


def _plot_recording(numbers: dict[str, Any], s: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    worst = int(np.argmax(numbers["replay"]["rmse_deg_per_joint"]))
    ax = axes[0, 0]
    ax.plot(s["time"], np.rad2deg(s["y_arm"][:, worst]), lw=1, label="arm (recorded)")
    ax.plot(s["time"], np.rad2deg(s["y_twin"][:, worst]), lw=1, label="twin (replayed)")
    ax.set(title=f"Replay, beta_{worst + 1} (RMSE {numbers['replay']['rmse_deg']:.3f} deg, "
           "all joints)", xlabel="t [s]", ylabel="deg")  # fmt: skip
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    t = np.arange(1, len(s["arm"]["step"]) + 1) * s["dt"]
    for j in range(s["arm"]["step"].shape[1]):
        (line,) = ax.plot(t, s["arm"]["step"][:, j], lw=1, label=f"beta_{j + 1}")
        ax.plot(t, s["twin"]["step"][:, j], "--", lw=1, color=line.get_color())
    ax.set(title="Step response (arm solid, twin dashed)", xlabel="t [s]",
           ylabel="joint rate per commanded joint rate")  # fmt: skip
    ax.legend(fontsize=6, ncol=3)
    ax = axes[1, 0]
    swing = int(np.argmax(np.ptp(s["y_arm"], axis=0)))
    for side, style in (("arm", "C0"), ("twin", "C1")):
        loop = s[side]["loop"]
        slow = loop["slow"][:, swing]
        for rising, marker in ((True, "^"), (False, "v")):
            pick = slow & (loop["rising"][:, swing] == rising)
            ax.plot(loop["implied_deg"][pick, swing], loop["joint_deg"][pick, swing], marker,
                    ms=1.5, color=style, alpha=0.4,
                    label=f"{side}, {'rising' if rising else 'falling'}")  # fmt: skip
    width = {k: numbers[k]["hysteresis_width_deg"][swing] for k in ("arm", "twin")}
    ax.set(title=f"Quasi-static loop, beta_{swing + 1} (width arm {width['arm']:.3f}, twin "
           f"{width['twin']:.3f} deg)", xlabel="angle the motors imply [deg]",
           ylabel="joint angle [deg]")  # fmt: skip
    ax.legend(fontsize=6, markerscale=4)
    ax = axes[1, 1]
    for j in range(s["y_arm"].shape[1]):
        fa, ft = s["arm"]["frequency"], s["twin"]["frequency"]
        (line,) = ax.semilogx(fa["freq_hz"][1:], fa["gain_db"][1:, j], lw=1, label=f"beta_{j + 1}")
        ax.semilogx(ft["freq_hz"][1:], ft["gain_db"][1:, j], "--", lw=1, color=line.get_color())
    ax.set(title="Frequency response (arm solid, twin dashed)", xlabel="f [Hz]",
           ylabel="joint angle per commanded joint rate [dB re 1 s]")  # fmt: skip
    ax.legend(fontsize=6, ncol=3)
    fig.suptitle(f"{numbers['name']} ({numbers['payload_kg']:g} kg) against the twin")
    fig.tight_layout()
    storage.save_figure(fig, path, dpi=100)
    plt.close(fig)


def _plot_summary(numbers: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    payloads = numbers["by_payload"]
    fig, ax = plt.subplots(figsize=(8, 4))
    n_joints = len(next(iter(payloads.values()))["rmse_deg_per_joint"])
    width = 0.8 / max(len(payloads), 1)
    for i, (kg, p) in enumerate(payloads.items()):
        x = np.arange(n_joints) + i * width
        ax.bar(x, p["rmse_deg_per_joint"], width, label=f"{kg} kg")
    ax.set_xticks(np.arange(n_joints) + 0.4 - width / 2, [f"beta_{j + 1}" for j in range(n_joints)])
    ax.set(title=f"Replay error of the twin ({numbers['twin']}) per joint and payload",
           ylabel="RMSE [deg]")  # fmt: skip
    ax.legend(fontsize=7)
    fig.tight_layout()
    storage.save_figure(fig, path, dpi=100)
    plt.close(fig)
