"""Automatic tuning of the PID baseline on the twin, against the error the MPC is judged by.

A strawman PID makes every comparison worthless, so its gains are searched, not guessed:

1. The joint-to-motor map ``M`` is identified from a dataset
   (:func:`controllers.pid.identify_joint_to_motor_map`).
2. A coarse log-spaced grid over (kp, ki/kp, kd) is run in closed loop on the twin along two
   tuning routes (quintic moves between the paper's points with dwells, the same kind of
   motion the MPC is scored on), scoring each by its worst mean absolute tracking error in
   degrees (``RunResult.metrics()["mae_deg"]``) over the routes. Runs that hit a joint stop,
   diverge, or end far from the target score as failures.
3. Nelder-Mead in log-gains refines the best grid point.

The gains are the same for every joint (three numbers); the map ``M`` carries the coupling.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from controllers.pid import PID, PIDGains, identify_joint_to_motor_map
from fcra_sim.arm import ArmError
from fcra_sim.closed_loop import PIDPolicy, Reference, run
from fcra_sim.config import ArmConfig
from fcra_sim.datasets import Dataset
from fcra_sim.experiments.tasks import FIVE_POINTS
from fcra_sim.kinematics import Kinematics
from fcra_sim.sim_arm import SimArm

FAILED = 1e3
"""Score (deg) of a run that failed."""


@dataclass(frozen=True)
class TuningResult:
    gains: PIDGains
    joint_to_motor: np.ndarray
    score_deg: float
    evaluations: int
    history: list[tuple[list[float], float]]

    def save(self, path: Path) -> None:
        """Gains and map as JSON (``PIDGains`` fields plus ``joint_to_motor`` and the score)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.gains.to_dict() | {
            "joint_to_motor": self.joint_to_motor.tolist(),
            "score_mae_deg": self.score_deg,
            "evaluations": self.evaluations,
        }
        path.write_text(json.dumps(d, indent=2) + "\n")


def load_pid(path: Path, dt: float, u_max: np.ndarray) -> PID:
    """A PID from a file written by :meth:`TuningResult.save`."""
    data = json.loads(Path(path).read_text())
    if "joint_to_motor" not in data:
        raise ValueError(f"{path}: no joint_to_motor map; make it with `fcra tune-pid`")
    return PID(PIDGains.load(path), np.array(data["joint_to_motor"]), dt, -u_max, u_max)


TUNING_ROUTES = ((1, 2, 0), (3, 4, 0))
"""Indices into FIVE_POINTS of the two tuning routes: P2 (E_s), P3 (E_e), P1; P4, P5, P1."""


def tuning_reference(
    cfg: ArmConfig,
    start: np.ndarray,
    route: tuple[int, ...] = TUNING_ROUTES[0],
    move_time: float = 2.0,
) -> Reference:
    """Quintic moves from ``start`` through the points of ``route``, with 1 s dwells."""
    kin = Kinematics(cfg)
    goals = [kin.inverse(FIVE_POINTS[i]).joint_angles for i in route]
    return Reference.via_points(np.vstack([start, *goals]), move_time, cfg.control_dt, 1.0)


def evaluate(
    gains: PIDGains, M: np.ndarray, cfg: ArmConfig, payload: float, seed: int = 0
) -> float:
    """Worst mean absolute tracking error (deg) of the PID over the tuning routes (each with
    its own noise seed); FAILED if any run fails. Taking the worst route keeps the search away
    from gains that are fast on one motion and marginally stable on another."""
    scores = []
    for k, route in enumerate(TUNING_ROUTES):
        with SimArm(cfg, payload=payload, seed=seed + k) as arm:
            ref = tuning_reference(cfg, arm.get_observation().joint_angles, route)
            pid = PID(gains, M, arm.dt, -arm.u_max, arm.u_max)
            try:
                result = run(arm, PIDPolicy(pid, arm.dt), ref)
            except ArmError:
                return FAILED
        metrics = result.metrics()
        if np.abs(result.y).max() > 0.97 * cfg.joint_range or metrics["final_error_deg"] > 5.0:
            return FAILED
        scores.append(metrics["mae_deg"])
    return max(scores)


def tune_pid(
    dataset: Dataset,
    cfg: ArmConfig | None = None,
    max_evaluations: int = 60,
    seed: int = 0,
) -> TuningResult:
    """Search PID gains for the arm and payload of ``dataset`` (see the module docstring)."""
    cfg = cfg or ArmConfig.from_dict(dataset.meta["arm_config"])
    M = identify_joint_to_motor_map(dataset.y, dataset.motor_angles)
    history: list[tuple[list[float], float]] = []

    def score(log_gains: np.ndarray) -> float:
        kp, ki, kd = np.exp(log_gains)
        value = evaluate(PIDGains(kp, ki, kd), M, cfg, dataset.payload, seed)
        history.append(([float(kp), float(ki), float(kd)], value))
        return value

    grid = itertools.product([2.0, 6.0, 18.0], [0.5, 2.0], [0.01, 0.1])
    starts = [np.log([kp, kp * ratio, kd]) for kp, ratio, kd in grid]
    best = min(starts, key=score)
    budget = max(max_evaluations - len(starts), 1)
    minimize(
        score, best, method="Nelder-Mead", options={"maxfev": budget, "xatol": 0.05, "fatol": 1e-3}
    )
    (kp, ki, kd), value = min(history, key=lambda h: h[1])
    return TuningResult(PIDGains(kp, ki, kd), M, value, len(history), history)
