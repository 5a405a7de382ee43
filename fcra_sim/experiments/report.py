"""The markdown of ``fcra reproduce``: one table per experiment beside the paper's numbers
(:data:`fcra_sim.experiments.paper.PAPER`), and ``REPORT.md`` that gathers them with their
figures. Every function reads the results as :mod:`fcra_sim.experiments.reproduce` returns
them (the entries of ``results.json``) and writes ``out/<table>.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcra_sim.experiments.paper import PAPER


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def write_table(out: Path, name: str, header, rows, note: str | None = None) -> None:
    """``out/name.md``: the table and an optional note under it."""
    text = markdown_table(header, rows) + (f"\n{note}\n" if note else "")
    (out / f"{name}.md").write_text(text)


def dsa_table(out: Path, table: dict) -> None:
    """``dsa_table.md``: Table II, the ``||K_j||`` of each probe (its pick in bold) beside the
    paper's pick."""
    loads = table["loads_kg"]
    rows = [
        [f"{r['payload_kg']:.3f}"]
        + [f"**{s:.4g}**" if j == r["selected"] else f"{s:.4g}" for j, s in enumerate(r["scores"])]
        + [f"{r['selected_load_kg']:g}", f"{paper:g}", f"{r['window_accuracy']:.0%}"]
        for r, paper in zip(table["runs"], PAPER["dsa_selected_kg"], strict=True)
    ]
    header = ["payload [kg]"] + [f"{x:g} kg" for x in loads]
    header += ["selected [kg]", "paper selects [kg]", "single windows right"]
    write_table(out, "dsa_table", header, rows)


def solve_time(out: Path, result: dict) -> None:
    """``solve_time.md``: solve time and tracking error of every case beside the paper's
    solve time."""
    rows = [
        [
            name,
            f"{v['datasets']} x {v['samples_per_dataset']}",
            f"{v['solve_ms_median']:.3f}",
            f"{v['solve_ms_p99']:.3f}",
            f"{v['mae_deg']:.3f}",
            f"{v['error_eq16']:.4g}",
            str(v["failed_solves"]),
            f"{PAPER['solve_ms']['dsa' if 'dsa' in name else 'pooled']:g}",
        ]
        for name, v in result["cases"].items()
    ]
    header = ["controller", "data", "median [ms]", "p99 [ms]", "MAE [deg]", "eq. 16 [deg^2]"]
    write_table(out, "solve_time", [*header, "failed solves", "paper [ms]"], rows)


def sweep_entry(panel: dict, l: int, i: int) -> str:
    """Entry ``i`` of a sweep panel's ``l`` row: the value, or why there is none."""
    value = panel["error_eq16"][str(l)][i]
    return f"({panel['status'][str(l)][i]})" if value is None else f"{value:.4g}"


def sweep(out: Path, result: dict, horizons: tuple[int, ...]) -> None:
    """``sweep_over_N.md`` and ``sweep_over_n_ini.md``: the two panels of Fig. 7, one column
    per horizon l of ``horizons``."""
    a, b = result["over_N"], result["over_n_ini"]
    rows_a = [[str(n)] + [sweep_entry(a, l, i) for l in horizons] for i, n in enumerate(a["N"])]
    bounds = ", ".join(f"l = {l}: N >= {v}" for l, v in a["bound_eq17"].items())
    write_table(
        out,
        "sweep_over_N",
        ["N"] + [f"l = {l}" for l in horizons],
        rows_a,
        f"eq. (16) in deg^2 at n_ini = {a['n_ini']}; eq. (17) bound (h = 15): {bounds}; "
        "(not PE): too few samples; (joint range): the run left the joint range",
    )
    rows_b = [[str(k)] + [sweep_entry(b, l, i) for l in horizons] for i, k in enumerate(b["n_ini"])]
    write_table(
        out,
        "sweep_over_n_ini",
        ["n_ini"] + [f"l = {l}" for l in horizons],
        rows_b,
        f"eq. (16) in deg^2 at N = {b['N']}",
    )


def repeatability(out: Path, table: dict) -> None:
    """``repeatability.md``: Table III per point and on average beside the paper's."""
    paper = PAPER["repeatability_points_mm"]
    rows = [
        [r["point"], f"{r['mean']:.3f}", f"{r['std']:.3f}", f"{r['three_sigma']:.3f}"]
        + [f"{x:.3f}" for x in p]
        for r, p in zip(table["points"], paper, strict=True)
    ]
    avg, pa = table["average"], PAPER["repeatability_mm"]
    rows.append(
        ["**Average**"]
        + [f"**{avg[k]:.3f}**" for k in ("mean", "std", "three_sigma")]
        + [f"{pa[k]:.3f}" for k in ("mean", "std", "three_sigma")]
    )
    header = ["pose", "mean [mm]", "std [mm]", "3-sigma [mm]"]
    header += ["paper mean", "paper std", "paper 3-sigma"]
    shipped, true = table["shipped"]["average"], table["end_effector"]["average"]
    cycles = table["per_cycle_mm"]
    first, last = np.mean(cycles[:5]), np.mean(cycles[-5:])
    note = (
        f"{table['cycles']} cycles, the paper's DDMPC (eq. 12, its weights, the DSA's dataset "
        f"for the whole run); positions from the forward kinematics of the measured joint "
        f"angles, as in the paper. Mean distance over the first / last 5 cycles: {first:.3f} / "
        f"{last:.3f} mm. The twin's end effector in the same run: mean {true['mean']:.3f}, "
        f"std {true['std']:.3f}, 3-sigma {true['three_sigma']:.3f} mm. The DDMPC as shipped "
        f"(velocity form, online selection): mean {shipped['mean']:.3f}, std "
        f"{shipped['std']:.3f}, 3-sigma {shipped['three_sigma']:.3f} mm"
    )
    write_table(out, "repeatability", header, rows, note)


def tracking(out: Path, result: dict) -> None:
    """``tracking.md``: Table IV per target and on average, the tuned and the grid PID and
    DDMPC beside the paper's PID and DDMPC, with the PIDs' gains."""
    paper = PAPER["tracking_deg"]
    names = ("pid", "pid_grid", "ddmpc")
    rows = [
        [f"TT{k + 1}", *(f"{result[n]['per_target'][k]:.3f}" for n in names)]
        + [f"{paper[n][k]:.3f}" for n in ("pid", "ddmpc")]
        for k in range(5)
    ]
    rows.append(
        ["**Average**", *(f"**{result[n]['mean']:.3f}**" for n in names)]
        + [f"{paper[f'{n}_mean']:.3f}" for n in ("pid", "ddmpc")]
    )
    gains = "; ".join(
        f"{n}: kp {result[n]['gains']['kp']:.3g}, ki {result[n]['gains']['ki']:.3g}, "
        f"kd {result[n]['gains']['kd']:.3g} ({result[n]['evaluations']} tuning runs, "
        f"{result[n]['tuning_score_deg']:.3f} deg on the tuning task)"
        for n in names
        if "gains" in result[n]
    )
    header = ["target", "PID tuned [deg]", "PID grid [deg]", "DDMPC [deg]"]
    write_table(
        out,
        "tracking",
        [*header, "paper PID", "paper DDMPC"],
        rows,
        f"mean |y - y_ref| over the joints and the segment (move + dwell). Gains: {gains}",
    )


def letters(out: Path, result: dict) -> None:
    """``letters.md``: path and tracking errors on the strokes, overall and per letter, mm."""
    rows = [
        [
            "path (nearest reference point)",
            f"{result['path_rms_mm']:.3f}",
            f"{result['path_max_mm']:.3f}",
        ],
        [
            "tracking (same time step)",
            f"{result['tracking_rms_mm']:.3f}",
            f"{result['tracking_max_mm']:.3f}",
        ],
    ] + [
        [f"path, letter {e['letter']}", f"{e['path_rms_mm']:.3f}", f"{e['path_max_mm']:.3f}"]
        for e in result["per_letter"]
    ]
    write_table(out, "letters", ["error on the strokes", "RMS [mm]", "max [mm]"], rows)


SECTIONS = [
    (
        "DSA (paper Table II)",
        "dsa_table",
        "dsa_table.png",
        "A PRBS probe at each payload, scored with eq. (15) over sliding windows of 16 samples "
        "and averaged (`experiments.dsa.dsa_table`). The magnitudes depend on the data scaling "
        "and the window, so only the pick compares with the paper.",
    ),
    (
        "Solve time per step (paper Sec. V-A: about 19 ms pooled, 4 ms after DSA)",
        "solve_time",
        "solve_time.png",
        "Task `es-ee` (E_s, then E_e, 1200 steps) at the run's payload. DDMPC condenses the "
        "predictor G offline: its QP has m l = 54 inputs whatever N, so pooling all data costs "
        "what one dataset costs; the paper's 19 vs 4 ms is the cost of a solve that grows with "
        "the data, which is what the DeePC rows (K as decision variables) show. `_small` rows: "
        "DDMPC on the DeePC's data, for an equal-data comparison. Times: the QP call per step on "
        "this machine.",
    ),
    (
        "Hyperparameters (paper Fig. 7): over N",
        "sweep_over_N",
        "sweep.png",
        "On the twin (the paper used the MLP forward model). Reference: a step from E_s to E_e; "
        "eq. (16) summed over the T_a = 1200 steps after it; DDMPC on the first N samples of the "
        "dataset nearest the payload (the default DDMPC: velocity form, R = 14).",
    ),
    ("Hyperparameters (paper Fig. 7): over n_ini", "sweep_over_n_ini", None, None),
    (
        "Position repeatability (paper Table III)",
        "repeatability",
        "repeatability.png",
        "DDMPC on IK joint targets, P1 -> ... -> P5 per cycle (2 s moves, 2 s dwells); the "
        "reached position is the forward kinematics of the measured joint angles at the end of "
        "each dwell, as the paper computes it (the twin's end-effector site beside it). The twin's "
        "cables creep under tension (recoverable and permanent, `ArmConfig.creep_*`), the "
        "paper's stated main cause; the first visit of P1 comes from the home pose.",
    ),
    (
        "Five-point tracking (paper Table IV)",
        "tracking",
        "tracking.png",
        "The PIDs are tuned on the twin by `experiments.pid_tuning` (its own task through P2, P3, "
        "P1); the DDMPC runs on the dataset the DSA probe picked.",
    ),
    (
        'Letters "SMC" (paper Fig. 10)',
        "letters",
        "letters.png",
        "IK of every path point (10 mm/s), tracked by DDMPC; end effector measured on the twin. "
        "Path error: distance to the nearest point of the reference stroke; tracking error: "
        "distance to the reference point of the same time step.",
    ),
]
"""(title, table, figure, how it was measured) of each REPORT.md section."""


def write_report(out: Path, results: dict) -> None:
    """``out/REPORT.md``: every table beside the paper's number, with its figure."""
    s = results["scale"]
    lines = [
        "# fcra reproduce: the paper's Sec. V on the twin\n",
        f"Twin defaults (noise, friction, hysteresis on), seed {results['seed']}, payload "
        f"{results['payload_kg']} kg in the closed-loop runs; {len(results['loads_kg'])} loads "
        f"x {s['samples']} samples; DSA probe pick: dataset {results['probe']['selected']} "
        f"({results['loads_kg'][results['probe']['selected']]:g} kg). Total "
        f"{results['seconds']['total']:.0f} s. Recordings: `rerun {out}/<name>.rrd`.\n",
    ]
    for title, table, figure, how in SECTIONS:
        lines.append(f"## {title}\n")
        if how:
            lines.append(f"{how}\n")
        lines.append((out / f"{table}.md").read_text())
        if figure:
            lines.append(f"![{table}]({figure})\n")
    (out / "REPORT.md").write_text("\n".join(lines))
