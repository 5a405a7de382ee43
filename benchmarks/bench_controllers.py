"""Speed and memory of the controllers at the paper's sizes (m = 9, c = 6, l = 6, n_ini = 2).

Run by hand (not by CI)::

    .venv/bin/python benchmarks/bench_controllers.py            # full run, a few minutes
    .venv/bin/python benchmarks/bench_controllers.py --quick    # small N, for a smoke test

Prints medians and ratios and writes ``benchmarks/results/controllers.json``. It measures

1. the whole controller step of :class:`controllers.SelectingController` (online selection
   by ``--criterion``, its vote, reference window and inverse-model feed-forward, QP,
   bookkeeping) and the DDMPC QP alone, in closed loop, with the input box only and with soft
   output and output-rate bounds too (``--paper``: eq. (12)'s DDMPC instead of the velocity
   form);
2. one eq. (15) call (:meth:`DataSelector.scores`, ``||K_j||``, and
   :meth:`DataSelector.objectives`) over 6 datasets of N = 120000;
3. the offline build of the 6 G matrices and selection factors from 6 x 120000 samples
   (wall time, tracemalloc peak, and the process's peak RSS);
4. side by side on the same QP: ours (OSQP set up once, vectors updated), the same condensed
   QP written plainly in CVXPY, and the DeePC form with the Hankel coefficients K as
   decision variables (:class:`controllers.deepc.DeePC`, OSQP set up once) at N = 1000,
   4000, 16000;
5. tracking error on one plant with one G from all datasets pooled against the DSA's G;
6. how often the DSA picks the right dataset on closed-loop windows, for windows 8, 16, 32;
7. with ``--twin DIR``: the step of ``fcra compare``'s ``ddmpc-online`` (built by
   :func:`fcra_sim.control.policies.selecting_mpc` on the datasets of DIR, timed around the
   policy's whole ``act`` as the campaign's ``step_ms_median``) on twin episodes of task
   "five" at 0, 1.25 and 2.5 kg (``--only-twin``: this alone, merged into ``--out``).

Data. ``--data DIR`` loads the twin's datasets (``fcra_sim.datasets.load_all``, pairs
``(u[t], y[t+1])``); without it a synthetic arm-like plant is used: each of the 9 motor
velocities passes a first-order cable filter (tau = 60 ms, weakly coupled), and the 6 joint
angles integrate J @ (filtered velocities), h = 9 + 6 = 15 states, 2e-4 rad encoder noise.
A "payload" p in 0..5 (0 to 2.5 kg) slows the filter and lowers the gain. The excitation is
random 0.1 s steps plus noise with a weak joint-space feedback that keeps the arm in range.
"""

from __future__ import annotations

import os

# Small dense problems on a shared machine: one BLAS thread is faster (and what the robot PC's
# 50 Hz loop should use); set before numpy loads. Override by exporting the variable.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import platform
import resource
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.ddmpc import DDMPC, DDMPCSettings
from controllers.deepc import DeePC
from controllers.selection import (
    CRITERIA,
    DataSelector,
    SelectingController,
    slack_weight_for_noise,
)
from controllers.trajectory import quintic_via
from controllers.weights import MPCWeights
from fcra_sim.parallel import machine

M_IN, C_OUT, N_INI, HORIZON, WINDOW = 9, 6, 2, 6, 8
DT = 0.02
WEIGHTS = MPCWeights.paper()  # the paper's weights (outputs in degrees there), in SI
U_MAX = 10.0  # rad/s motor velocity limit
SOFT = {"y_min": -1.2, "y_max": 1.2, "dy_min": -0.05, "dy_max": 0.05}  # rad, rad/step
NOISE = 2e-4  # rad

Dataset = tuple[np.ndarray, np.ndarray]


# ---------------------------------------------------------------- synthetic plant
@dataclass(frozen=True)
class Plant:
    """x = [filtered motor velocities (9), joint angles (6)]; y = joint angles."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    J: np.ndarray  # joint velocity per filtered motor velocity [6, 9]
    J_pinv: np.ndarray  # [9, 6]

    def inverse_model(self, q: np.ndarray) -> np.ndarray:
        """Joint angles [B, 6] -> motor angles [B, 9] (the kinematic part, up to offsets)."""
        return q @ self.J_pinv.T


def arm_like_plant(payload_index: int, seed: int = 0) -> Plant:
    rng = np.random.default_rng(seed)
    J0 = 0.15 * rng.standard_normal((C_OUT, M_IN))
    coupling = 0.02 * rng.standard_normal((M_IN, M_IN))
    tau = 0.06 * (1.0 + 0.15 * payload_index)
    a = np.exp(-DT / tau)
    J = J0 * (1.0 - 0.05 * payload_index)
    A = np.block([[a * np.eye(M_IN) + coupling, np.zeros((M_IN, C_OUT))], [DT * J, np.eye(C_OUT)]])
    B = np.vstack([(1.0 - a) * np.eye(M_IN), np.zeros((C_OUT, M_IN))])
    C = np.hstack([np.zeros((C_OUT, M_IN)), np.eye(C_OUT)])
    return Plant(A, B, C, J, np.linalg.pinv(J))


def record(plant: Plant, n: int, seed: int) -> Dataset:
    """An excitation experiment: pairs (u[t], y[t+1]) of n samples, y with encoder noise."""
    rng = np.random.default_rng(seed)
    steps = np.repeat(rng.uniform(-4.0, 4.0, (n // 5 + 1, M_IN)), 5, axis=0)[:n]
    excite = steps + 0.5 * rng.standard_normal((n, M_IN))
    back = 2.0 * plant.J_pinv  # weak joint feedback (0.5 s) keeping the arm in range
    x = np.zeros(plant.A.shape[0])
    u = np.empty((n, M_IN))
    y = np.empty((n, C_OUT))
    for t in range(n):
        u[t] = np.clip(excite[t] - back @ x[M_IN:], -U_MAX, U_MAX)
        x = plant.A @ x + plant.B @ u[t]
        y[t] = plant.C @ x
    return u, y + NOISE * rng.standard_normal(y.shape)


def synthetic_datasets(n_samples: int, count: int = 6) -> list[Dataset]:
    return [record(arm_like_plant(p), n_samples, seed=100 + p) for p in range(count)]


def twin_datasets(folder: str) -> list[Dataset]:
    from fcra_sim import datasets  # only for real data; the controllers never import it

    return [(ds.u[:-1], ds.y[1:]) for ds in datasets.load_all(folder)]


# ---------------------------------------------------------------- closed loop
def reference(steps: int, seed: int) -> np.ndarray:
    """Quintic moves through random joint points, 2 s each, [steps + HORIZON, 6] rad."""
    rng = np.random.default_rng(seed)
    n_pts = steps // 100 + 2
    pts = np.vstack([np.zeros(C_OUT), rng.uniform(-0.5, 0.5, (n_pts - 1, C_OUT))])
    q = quintic_via(pts, 2.0, DT)[1]
    return np.vstack([q, np.repeat(q[-1:], steps + HORIZON, axis=0)])[: steps + HORIZON + 1]


def closed_loop(
    plant: Plant,
    step: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, float]],
    steps: int,
    n_past: int,
    seed: int = 0,
    trace: list | None = None,
) -> dict:
    """Run ``step(u_past, y_past, y_ref_window, y_ref_now) -> (u, qp_time)``; per-step times.
    With ``trace``, the (u, measured y) pairs are appended to it."""
    rng = np.random.default_rng(seed)
    ref = reference(steps, seed)
    x = np.zeros(plant.A.shape[0])
    u_past, y_past = np.zeros((n_past, M_IN)), np.zeros((n_past, C_OUT))
    whole, qp, err = np.empty(steps), np.empty(steps), np.empty((steps, C_OUT))
    for t in range(steps):
        t0 = time.perf_counter()
        u, qp[t] = step(u_past, y_past, ref[t + 1 : t + 1 + HORIZON], ref[t])
        u_past[:-1] = u_past[1:]
        u_past[-1] = u
        whole[t] = time.perf_counter() - t0
        x = plant.A @ x + plant.B @ u
        y = plant.C @ x + NOISE * rng.standard_normal(C_OUT)
        y_past[:-1] = y_past[1:]
        y_past[-1] = y
        err[t] = plant.C @ x - ref[t + 1]
        if trace is not None:
            trace.append((u.copy(), y))
    return {
        "step_ms_median": float(np.median(whole) * 1e3),
        "step_ms_p99": float(np.percentile(whole, 99) * 1e3),
        "qp_ms_median": float(np.median(qp) * 1e3),
        # eq. (16) against the moving reference, and mean absolute error in degrees
        "error_eq16": float(np.sum(err**2) / C_OUT),
        "mae_deg": float(np.degrees(np.mean(np.abs(err)))),
    }


def selecting_step(ctl: SelectingController, chosen: list[int], iterations: list[int]):
    def step(u_past, y_past, y_win, y_now):
        res = ctl.solve(u_past, y_past, y_win, y_ref_now=y_now)
        chosen.append(ctl.index)
        iterations.append(res.iterations)
        return res.command, res.solve_time

    return step


def single_step(mpc: DDMPC, plant: Plant):
    def step(u_past, y_past, y_win, y_now):
        motor = plant.inverse_model(np.vstack([y_now, y_win]))
        res = mpc.solve(u_past, y_past, y_win, u_ref=np.diff(motor, axis=0) / DT)
        return res.command, res.solve_time

    return step


# ---------------------------------------------------------------- baselines in CVXPY
def cvxpy_condensed(G: np.ndarray, soft: bool):
    """The same QP as DDMPC (y = G [w; u] substituted), written plainly in CVXPY."""
    import cvxpy as cp

    l, m, c = HORIZON, M_IN, C_OUT
    n_w = (m + c) * N_INI
    w = cp.Parameter(n_w)
    y_tar, u_tar, y_ter = cp.Parameter((l, c)), cp.Parameter((l, m)), cp.Parameter(c)
    u = cp.Variable((l, m))
    y_flat = G[:, :n_w] @ w + G[:, n_w:] @ cp.vec(u, order="C")
    y = cp.reshape(y_flat, (l, c), order="C")
    u0, y0 = w[m * (N_INI - 1) : m * N_INI], w[n_w - c :]
    du = cp.vstack([cp.reshape(u[0] - u0, (1, m), order="C"), u[1:] - u[:-1]])
    dy = cp.vstack([cp.reshape(y[0] - y0, (1, c), order="C"), y[1:] - y[:-1]])
    W = WEIGHTS
    cost = (
        W.Q * cp.sum_squares(y - y_tar)
        + W.R * cp.sum_squares(u - u_tar)
        + W.F * cp.sum_squares(du)
        + W.P * cp.sum_squares(dy)
        + W.S * cp.sum_squares(y[l - 1] - y_ter)
    )
    cons = [u <= U_MAX, u >= -U_MAX]
    if soft:
        e_y, e_dy = cp.Variable((l, c), nonneg=True), cp.Variable((l, c), nonneg=True)
        cost += 1e6 * (cp.sum_squares(e_y) + cp.sum_squares(e_dy)) + 1e5 * (
            cp.sum(e_y) + cp.sum(e_dy)
        )
        cons += [
            y <= SOFT["y_max"] + e_y,
            y >= SOFT["y_min"] - e_y,
            dy <= SOFT["dy_max"] + e_dy,
            dy >= SOFT["dy_min"] - e_dy,
        ]
    prob = cp.Problem(cp.Minimize(cost), cons)
    return prob, (w, y_tar, u_tar, y_ter), u


def time_cvxpy(prob, params, values: Sequence[tuple], repeats: int) -> float:
    """Median wall time of prob.solve over ``values`` (parameter tuples), after one warm-up."""
    import cvxpy as cp

    times = []
    for k in range(repeats + 1):
        for p, v in zip(params, values[k % len(values)], strict=True):
            p.value = v
        t0 = time.perf_counter()
        prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-4, eps_rel=1e-4)
        if k:
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ---------------------------------------------------------------- twin episodes
TWIN_PAYLOADS = (0.0, 1.25, 2.5)  # kg: the ends of the dataset range and a held-out load


def twin_step(folder: str, payloads: Sequence[float] = TWIN_PAYLOADS, task: str = "five"):
    """Step time [ms] of the online DDMPC of ``fcra compare`` on twin episodes (sensor seed 0),
    median and p99 over all steps and per payload, with each episode's MAE [deg]."""
    from fcra_sim import datasets
    from fcra_sim.config import ArmConfig
    from fcra_sim.control.episode import episode
    from fcra_sim.control.metrics import MeasuredPolicy
    from fcra_sim.control.policies import selecting_mpc
    from fcra_sim.control.tasks import task_reference
    from fcra_sim.twin.sim_arm import SimArm

    cfg = ArmConfig()
    data = datasets.load_all(folder)
    u_max = np.full(cfg.n_motors, cfg.motor_max_velocity)
    per_payload, all_ms = {}, []
    for payload in payloads:
        policy = MeasuredPolicy(selecting_mpc(data, u_max, cfg.control_dt))
        result = episode(
            SimArm(cfg, payload=payload, seed=0),
            lambda arm, policy=policy: policy,
            lambda start: task_reference(task, cfg, start),
        )
        ms = result.solve_time * 1e3
        all_ms.append(ms)
        per_payload[f"{payload:g}"] = {
            "step_ms_median": float(np.median(ms)),
            "step_ms_p99": float(np.percentile(ms, 99)),
            "mae_deg": result.metrics()["mae_deg"],
        }
    ms = np.concatenate(all_ms)
    return {
        "task": task,
        "data": folder,
        "step_ms_median": float(np.median(ms)),
        "step_ms_p99": float(np.percentile(ms, 99)),
        "target_ms": 0.25,
        "per_payload": per_payload,
        "load_average_1min": os.getloadavg()[0],
    }


def print_twin(r: dict) -> None:
    """The twin episodes' step times, over all and one line per payload."""
    print(
        f"ddmpc-online step on twin episodes ({r['task']}, load average "
        f"{r['load_average_1min']:.2f}): {r['step_ms_median']:.3f} ms median, p99 "
        f"{r['step_ms_p99']:.3f}   [target 0.25 ms]"
    )
    for payload, v in r["per_payload"].items():
        print(f"  {payload} kg: {v['step_ms_median']:.3f} ms, MAE {v['mae_deg']:.3f} deg")


# ---------------------------------------------------------------- main
def build(datasets: list[Dataset], soft: bool, criterion: str, paper: bool):
    plants = [arm_like_plant(p) for p in range(len(datasets))]
    settings = DDMPCSettings(eq12=paper, weights=WEIGHTS).box(U_MAX)
    return SelectingController(
        datasets,
        n_ini=N_INI,
        horizon=HORIZON,
        criterion=criterion,
        window=WINDOW,
        vote_steps=25,
        switch_margin=0.1,
        slack_weight=slack_weight_for_noise(NOISE, datasets[0][0].shape[0], WINDOW),
        inverse_models=[p.inverse_model for p in plants],
        dt=DT,
        settings=settings.replace(**SOFT) if soft else settings,
    )


def median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="folder of twin datasets (default: synthetic plant)")
    ap.add_argument("--samples", type=int, default=120_000, help="samples per dataset")
    ap.add_argument("--steps", type=int, default=1000, help="closed-loop steps per case")
    ap.add_argument("--quick", action="store_true", help="N = 5000, 300 steps, small DeePC")
    ap.add_argument("--criterion", choices=CRITERIA, default="prediction", help="selection")
    ap.add_argument("--paper", action="store_true", help="eq. (12) DDMPC, not the velocity form")
    ap.add_argument("--twin", metavar="DIR", help="also time ddmpc-online on twin episodes")
    ap.add_argument("--only-twin", action="store_true", help="only that, merged into --out")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "controllers.json"))
    args = ap.parse_args(argv)
    path = Path(args.out)
    if args.only_twin:
        if not args.twin:
            ap.error("--only-twin needs --twin DIR")
        merged = json.loads(path.read_text()) if path.exists() else {}
        merged["twin_episode_step"] = twin_step(args.twin)
        print_twin(merged["twin_episode_step"])
        path.write_text(json.dumps(merged, indent=2) + "\n")
        print(f"wrote {path}")
        return 0
    n, steps = (5000, 300) if args.quick else (args.samples, args.steps)
    deepc_sizes = (1000, 4000) if args.quick else (1000, 4000, 16000)
    out: dict = {
        "config": {
            "m": M_IN,
            "c": C_OUT,
            "horizon": HORIZON,
            "n_ini": N_INI,
            "window": WINDOW,
            "criterion": args.criterion,
            "paper": args.paper,
            "N": n,
            "datasets": 6,
            "dt": DT,
            "data": args.data or "synthetic arm-like plant",
            "machine": machine(),
            "load_average_1min": os.getloadavg()[0],
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "python": platform.python_version(),
        }
    }

    t0 = time.perf_counter()
    datasets = twin_datasets(args.data) if args.data else synthetic_datasets(n)
    print(
        f"data: {len(datasets)} x {datasets[0][0].shape[0]} samples "
        f"({time.perf_counter() - t0:.1f} s to make)"
    )

    # 3. offline build: wall time, then tracemalloc peak in a second build.
    t0 = time.perf_counter()
    ctl = build(datasets, False, args.criterion, args.paper)
    build_s = time.perf_counter() - t0
    tracemalloc.start()
    build(datasets, False, args.criterion, args.paper)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out["offline_build"] = {
        "seconds": build_s,
        "tracemalloc_peak_MB": peak / 2**20,
        "max_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "target_seconds": 20.0,
        "target_peak_MB": 2048.0,
    }
    print(
        f"offline build of {len(datasets)} G + selector factors: {build_s:.2f} s, "
        f"peak {peak / 2**20:.0f} MB (tracemalloc), max RSS "
        f"{out['offline_build']['max_rss_MB']:.0f} MB   [targets 20 s, 2 GB]"
    )

    # 2. one eq. (15) call.
    rng = np.random.default_rng(1)
    u_w, y_w = (
        datasets[2][0][500:508],
        datasets[2][1][500:508] + NOISE * rng.standard_normal((8, 6)),
    )
    selector = DataSelector(
        datasets, WINDOW, slack_weight_for_noise(NOISE, datasets[0][0].shape[0], WINDOW)
    )
    dsa = median_time(lambda: selector.scores(u_w, y_w), 2000)
    objective = median_time(lambda: selector.objectives(u_w, y_w), 2000)
    out["dsa_call"] = {
        "ms_median": dsa * 1e3,
        "objective_ms_median": objective * 1e3,
        "datasets": len(datasets),
        "target_ms": 0.1,
        "selected": selector.select(u_w, y_w),
        "selected_by_objective": int(np.argmin(selector.objectives(u_w, y_w))),
        "true": 2,
    }
    print(
        f"eq. (15) over {len(datasets)} datasets: ||K_j|| {dsa * 1e3:.4f} ms, objective "
        f"{objective * 1e3:.4f} ms median   [target 0.1 ms]  (window from dataset 2 selects "
        f"{out['dsa_call']['selected']} / {out['dsa_call']['selected_by_objective']})"
    )

    # 1. closed loop, whole controller step and QP alone.
    plant = arm_like_plant(2)
    out["controller_step"] = {}
    for soft in (False, True):
        c = ctl if not soft else build(datasets, True, args.criterion, args.paper)
        chosen, iters = [], []
        r = closed_loop(plant, selecting_step(c, chosen, iters), steps, c.n_past)
        r["osqp_iterations_median"] = float(np.median(iters))
        r["osqp_iterations_max"] = int(np.max(iters))
        r["selected_counts"] = np.bincount(chosen, minlength=len(datasets)).tolist()
        key = "box_and_soft_output_bounds" if soft else "input_box_only"
        out["controller_step"][key] = r
        print(
            f"controller step ({key}): whole {r['step_ms_median']:.3f} ms median "
            f"(p99 {r['step_ms_p99']:.3f}), QP {r['qp_ms_median']:.3f} ms   [target 0.25 ms]; "
            f"MAE {r['mae_deg']:.3f} deg; OSQP iterations median "
            f"{r['osqp_iterations_median']:.0f}, max {r['osqp_iterations_max']}; "
            f"steps per selected dataset {r['selected_counts']} (plant 2)"
        )

    # 5. pooled "all data" G against the DSA's G on plant 2.
    pooled_settings = DDMPCSettings.paper() if args.paper else DDMPCSettings()
    pooled = DDMPC(datasets, n_ini=N_INI, horizon=HORIZON, settings=pooled_settings.box(U_MAX))
    r_pool = closed_loop(plant, single_step(pooled, plant), steps, pooled.n_past)
    r_dsa = out["controller_step"]["input_box_only"]
    out["pooled_vs_dsa"] = {
        "pooled": r_pool,
        "dsa": r_dsa,
        "mae_ratio_pooled_over_dsa": r_pool["mae_deg"] / r_dsa["mae_deg"],
    }
    print(
        f"tracking on payload 2: pooled G MAE {r_pool['mae_deg']:.3f} deg, eq.16 "
        f"{r_pool['error_eq16']:.4g}; DSA G MAE {r_dsa['mae_deg']:.3f} deg, eq.16 "
        f"{r_dsa['error_eq16']:.4g}"
    )

    # DSA on closed-loop windows of plant 2 against the window length (20000-sample prefixes
    # of the datasets keep the depth-32 factors quick).
    trace: list = []
    closed_loop(plant, single_step(ctl.mpcs[2], plant), steps, ctl.mpcs[2].n_past, trace=trace)
    u_cl = np.array([t[0] for t in trace])
    y_cl = np.array([t[1] for t in trace])
    prefix = [(u[:20000], y[:20000]) for u, y in datasets]
    out["dsa_window_study"] = {}
    for L in (8, 16, 32):
        lam = slack_weight_for_noise(NOISE, len(prefix[0][0]), L)
        sel = DataSelector(prefix, window=L, slack_weight=lam)
        picks = [sel.select(u_cl[t - L : t], y_cl[t - L : t]) for t in range(L, len(u_cl))]
        frac = float(np.mean(np.array(picks) == 2))
        out["dsa_window_study"][str(L)] = {
            "fraction_correct": frac,
            "counts": np.bincount(picks, minlength=6).tolist(),
        }
        print(f"DSA on closed-loop windows of plant 2, window {L}: {frac:.0%} pick dataset 2")

    # 4. the same QP in CVXPY, and DeePC with K as variables, against ours (all eq. 12's form).
    u2, y2 = datasets[2]
    mpc = DDMPC(u2, y2, N_INI, HORIZON, settings=DDMPCSettings.paper().box(U_MAX))
    u_ini, y_ini = datasets[2][0][:N_INI], datasets[2][1][:N_INI]
    y_ref = reference(10, 3)[1 : 1 + HORIZON]
    ours = median_time(lambda: mpc.solve(u_ini, y_ini, y_ref), 500)
    prob, params, _ = cvxpy_condensed(mpc.G, soft=False)
    w_val = np.r_[u_ini.ravel(), y_ini.ravel()]
    cvx = time_cvxpy(prob, params, [(w_val, y_ref, np.zeros((HORIZON, M_IN)), y_ref[-1])], 50)
    out["qp_side_by_side"] = {
        "ours_ms": ours * 1e3,
        "cvxpy_condensed_ms": cvx * 1e3,
        "ratio_cvxpy_over_ours": cvx / ours,
        "deepc": {},
    }
    print(f"same QP: ours {ours * 1e3:.3f} ms, plain CVXPY {cvx * 1e3:.2f} ms ({cvx / ours:.0f}x)")
    for nd in deepc_sizes:
        t0 = time.perf_counter()
        deepc = DeePC(u2[:nd], y2[:nd], N_INI, HORIZON, u_min=-U_MAX, u_max=U_MAX)
        setup = time.perf_counter() - t0
        dt_solve = median_time(lambda d=deepc: d.solve(u_ini, y_ini, y_ref), 3)
        out["qp_side_by_side"]["deepc"][str(nd)] = {
            "solve_ms": dt_solve * 1e3,
            "setup_s": setup,
            "ratio_over_ours": dt_solve / ours,
        }
        print(
            f"DeePC (K as variables, controllers.deepc) N={nd}: {dt_solve * 1e3:.1f} ms per "
            f"solve ({dt_solve / ours:.0f}x ours), setup {setup:.1f} s"
        )

    if args.twin:
        out["twin_episode_step"] = twin_step(args.twin)
        print_twin(out["twin_episode_step"])

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
