"""The markdown of ``fcra reproduce``: one table per experiment beside the paper's numbers
(:data:`fcra_sim.experiments.paper.PAPER`), and ``REPORT.md`` that gathers them with their
figures. Every table is a pure function of the results as
:func:`fcra_sim.experiments.reproduce.reproduce` returns them (``results.json``), so the text
in ``out/<table>.md``, in ``REPORT.md`` and in the docs (``fcra report --docs``) is one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim import storage
from fcra_sim.experiments.paper import PAPER
from fcra_sim.parallel import machine_name


def markdown_table(header: list[str], rows: list[list[str]], note: str | None = None) -> str:
    """A GitHub markdown table, and an optional note under it."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    table = "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
    return table + (f"\n{note}\n" if note else "")


def dsa_table(table: dict) -> str:
    """Table II (``results["dsa_table"]``): the ``||K_j||`` of each probe (its pick in bold)
    beside the paper's pick."""
    loads = table["loads_kg"]
    rows = [
        [f"{r['payload_kg']:.3f}"]
        + [f"**{s:.4g}**" if j == r["selected"] else f"{s:.4g}" for j, s in enumerate(r["scores"])]
        + [f"{r['selected_load_kg']:g}", f"{paper:g}", f"{r['window_accuracy']:.0%}"]
        for r, paper in zip(table["runs"], PAPER["dsa_selected_kg"], strict=True)
    ]
    header = ["payload [kg]"] + [f"{x:g} kg" for x in loads]
    header += ["selected [kg]", "paper selects [kg]", "single windows right"]
    return markdown_table(header, rows)


SOLVE_TIME_CASES = {
    "ddmpc_pooled": "DDMPC, one G from all data pooled",
    "ddmpc_dsa": "DDMPC, DSA's dataset, online selection",
    "ddmpc_pooled_small": "DDMPC pooled, same data as DeePC",
    "ddmpc_dsa_small": "DDMPC DSA, same data as DeePC",
    "deepc_pooled_small": "DeePC (K as variables), pooled",
    "deepc_dsa_small": "DeePC (K as variables), DSA",
}
"""What each case of ``results["solve_time_ms"]["cases"]`` runs."""


def solve_time(result: dict) -> str:
    """Solve time and tracking error of every case (``results["solve_time_ms"]``) beside the
    paper's solve time."""
    rows = [
        [
            SOLVE_TIME_CASES[name],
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
    return markdown_table([*header, "failed solves", "paper [ms]"], rows)


def sweep_entry(panel: dict, l: int, i: int) -> str:
    """Entry ``i`` of a sweep panel's ``l`` row: the value, or why there is none."""
    value = panel["error_eq16"][str(l)][i]
    return f"({panel['status'][str(l)][i]})" if value is None else f"{value:.4g}"


def sweep_over_N(result: dict, horizons: tuple[int, ...]) -> str:
    """Fig. 7 (a) (``results["sweep"]``): eq. (16) over N, one column per horizon l."""
    a = result["over_N"]
    rows = [[str(n)] + [sweep_entry(a, l, i) for l in horizons] for i, n in enumerate(a["N"])]
    bounds = ", ".join(f"l = {l}: N >= {v}" for l, v in a["bound_eq17"].items())
    return markdown_table(
        ["N"] + [f"l = {l}" for l in horizons],
        rows,
        f"eq. (16) in deg^2 at n_ini = {a['n_ini']}; eq. (17) bound (h = 15): {bounds}; "
        "(not PE): too few samples; (joint range): the run left the joint range",
    )


def sweep_over_n_ini(result: dict, horizons: tuple[int, ...]) -> str:
    """Fig. 7 (b) (``results["sweep"]``): eq. (16) over n_ini, one column per horizon l."""
    b = result["over_n_ini"]
    rows = [[str(k)] + [sweep_entry(b, l, i) for l in horizons] for i, k in enumerate(b["n_ini"])]
    return markdown_table(
        ["n_ini"] + [f"l = {l}" for l in horizons], rows, f"eq. (16) in deg^2 at N = {b['N']}"
    )


def repeatability(table: dict) -> str:
    """Table III (``results["repeatability_mm"]``) per point and on average beside the
    paper's."""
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
    return markdown_table(header, rows, note)


def tracking(result: dict) -> str:
    """Table IV (``results["tracking_deg"]``) per target and on average, the tuned and the
    grid PID and DDMPC beside the paper's PID and DDMPC, with the PIDs' gains."""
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
    return markdown_table(
        [*header, "paper PID", "paper DDMPC"],
        rows,
        f"mean |y - y_ref| over the joints and the segment (move + dwell). Gains: {gains}",
    )


def letters(result: dict) -> str:
    """Path and tracking errors on the strokes (``results["letters"]``), overall and per
    letter, mm."""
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
    return markdown_table(["error on the strokes", "RMS [mm]", "max [mm]"], rows)


TABLES: dict[str, Callable[[dict[str, Any]], str]] = {
    "dsa_table": lambda r: dsa_table(r["dsa_table"]),
    "solve_time": lambda r: solve_time(r["solve_time_ms"]),
    "sweep_over_N": lambda r: sweep_over_N(r["sweep"], tuple(r["scale"]["sweep_horizons"])),
    "sweep_over_n_ini": lambda r: sweep_over_n_ini(r["sweep"], tuple(r["scale"]["sweep_horizons"])),
    "repeatability": lambda r: repeatability(r["repeatability_mm"]),
    "tracking": lambda r: tracking(r["tracking_deg"]),
    "letters": lambda r: letters(r["letters"]),
}
"""Each table of ``fcra reproduce`` by file name (``out/<name>.md``), from the whole results."""


def _stats(average: dict) -> str:
    return " / ".join(f"{average[k]:.3f}" for k in ("mean", "std", "three_sigma"))


def summary(results: dict[str, Any]) -> str:
    """The DSA's picks (Table II), the repeatability (Table III) and the letters in one
    table, twin beside paper: REPORT.md's first section and the docs' summary."""
    runs, rep = results["dsa_table"]["runs"], results["repeatability_mm"]
    letters_ = results["letters"]
    probes = ", ".join(f"{r['payload_kg']:.3f}" for r in runs)
    picks = ", ".join(f"{r['selected_load_kg']:g}" for r in runs)
    right = ", ".join(f"{r['window_accuracy']:.0%}" for r in runs)
    rows = [
        [
            f"DSA: datasets selected by probes at {probes} kg",
            f"{picks} kg (single windows right: {right})",
            ", ".join(f"{x:g}" for x in PAPER["dsa_selected_kg"]) + " kg",
        ],
        [
            f"repeatability, {len(rep['points'])} points x {rep['cycles']} cycles, the paper's "
            "DDMPC, joint encoders: mean / std / 3-sigma, mm",
            _stats(rep["average"]),
            _stats(PAPER["repeatability_mm"]),
        ],
        ["the same from the twin's end effector, mm", _stats(rep["end_effector"]["average"]), ""],
        ["the same with the DDMPC as shipped, mm", _stats(rep["shipped"]["average"]), ""],
        [
            'letters "SMC" through IK and DDMPC: path error RMS / max, mm',
            f"{letters_['path_rms_mm']:.3f} / {letters_['path_max_mm']:.3f}",
            "",
        ],
    ]
    return markdown_table(["figure", "twin", "paper"], rows)


def measured(results: dict[str, Any]) -> str:
    """How the results were made, in one line: the command, the machine, the scale (named a
    quick run when smaller than the paper's) and the total time."""
    s = results["scale"]
    paper = (PAPER["samples_per_load"], PAPER["repeatability_cycles"])
    scale = (
        "the paper's scale"
        if (s["samples"], s["cycles"]) == paper
        else f"a quick run: the paper's is {paper[0]} samples per load and {paper[1]} cycles"
    )
    command = results.get("command") or "fcra reproduce"
    where = machine_name(results["machine"]) if results.get("machine") else "machine not recorded"
    return (
        f"Measured with `{command}` ({where}): {len(results['loads_kg'])} loads x "
        f"{s['samples']} samples, {s['cycles']} repeatability cycles ({scale}); "
        f"{results['seconds']['total']:.0f} s in all.\n"
    )


SUMMARY_TITLE = "DSA (Table II), repeatability (Table III) and letters"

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


def report_markdown(results: dict[str, Any], out: Path) -> str:
    """``REPORT.md``: :func:`measured`, the :func:`summary`, then every table of
    :data:`TABLES` beside the paper's number, with its figure; ``out`` is the folder named
    for the recordings."""
    pick = results["probe"]["selected"]
    lines = [
        "# fcra reproduce: the paper's Sec. V on the twin\n",
        measured(results),
        f"Twin defaults (noise, friction, hysteresis on), seed {results['seed']}, payload "
        f"{results['payload_kg']} kg in the closed-loop runs; DSA probe pick: dataset {pick} "
        f"({results['loads_kg'][pick]:g} kg). Recordings: `rerun {out}/<name>.rrd`.\n",
        f"## {SUMMARY_TITLE}\n",
        summary(results),
    ]
    for title, table, figure, how in SECTIONS:
        lines.append(f"## {title}\n")
        if how:
            lines.append(f"{how}\n")
        lines.append(TABLES[table](results))
        if figure:
            lines.append(f"![{table}]({figure})\n")
    return "\n".join(lines)


def write_report(out: Path, results: dict[str, Any]) -> None:
    """``out/<table>.md`` for each of :data:`TABLES` and ``out/REPORT.md`` (atomic writes)."""
    for name, render in TABLES.items():
        storage.write_text(out / f"{name}.md", render(results))
    storage.write_text(out / "REPORT.md", report_markdown(results, out))
