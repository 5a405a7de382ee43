"""The comparison campaign's report: its summary tables (per controller and load, and per
controller over the grid), the goals it is measured against, the markdown, JSON and CSV (one
row per cell) it writes beside the cells, and its figures (the MAE heat map over payload and
controller, the error after a mid-task load change).

Reads a finished (or partial) :class:`~fcra_sim.experiments.compare.Campaign`; runs nothing.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim.control.metrics import cvar
from fcra_sim.experiments.compare import Campaign
from fcra_sim.experiments.compare_spec import (
    CHANGE_TASK,
    CHANGE_TIME,
    HELD_OUT,
    RECOVERY_DEG,
    Spec,
)
from fcra_sim.storage import save_figure, write_text


def _ok(r: dict) -> bool:
    return r.get("failure") is None and "mae_deg" in r


def _mean(rs: list[dict], key: str) -> float | None:
    values = [r[key] for r in rs if r.get(key) is not None]
    return float(np.mean(values)) if values else None


def _aggregate(rs: list[dict], seeds: int) -> dict[str, Any]:
    """The metrics of the runs ``rs`` (over tasks and seeds) as one row; ``seeds``: the
    grid's seed count (the CVaR needs at least 3)."""
    ok = [r for r in rs if _ok(r)]
    failures = sum(r.get("failure") is not None for r in rs)
    row: dict[str, Any] = {
        "runs": len(rs),
        "failures": failures,
        "failure_rate": failures / len(rs) if rs else None,
        "failed_solves": sum(r.get("failed_solves", 0) for r in rs),
    }
    for k in ("mae_deg", "rmse_deg", "tool_rmse_mm", "tool_mae_mm", "final_error_deg",
              "error_eq16", "steady_state_deg", "velocity_limit_share"):  # fmt: skip
        row[k] = _mean(ok, k)
    for k in ("max_error_deg", "tool_max_mm", "step_ms_p99", "step_ms_max"):
        row[k] = max((r[k] for r in ok if r.get(k) is not None), default=None)
    row["mae_worst_deg"] = max((r["mae_deg"] for r in ok), default=None)
    row["mae_cvar10_deg"] = cvar([r["mae_deg"] for r in ok]) if seeds >= 3 else None
    settled = [r.get("settling_s_max") for r in ok if r.get("unsettled_moves") is not None]
    row["settling_s_max"] = None if not settled or None in settled else max(settled)
    row["unsettled_moves"] = sum(r.get("unsettled_moves") or 0 for r in ok) if settled else None
    margins = [
        r["joint_limit_margin_deg"] for r in ok if r.get("joint_limit_margin_deg") is not None
    ]
    row["joint_limit_margin_deg"] = min(margins, default=None)
    for k in ("slack_events", "over_tension_events"):
        counts = [r[k] for r in ok if r.get(k) is not None]
        row[k] = int(sum(counts)) if counts else None
    p50 = [r["step_ms_p50"] for r in ok if r.get("step_ms_p50") is not None]
    row["step_ms_p50"] = float(np.median(p50)) if p50 else None
    row["threads"] = next((r["threads"] for r in ok if r.get("threads")), None)
    if any("recovery_s" in r for r in rs):
        rec = [r.get("recovery_s") for r in rs]
        row["recovery_s_max"] = None if None in rec or not ok else max(rec)
        row["recovered"] = sum(x is not None for x in rec)
    return row


def summarize(camp: Campaign) -> dict[str, Any]:
    """Per controller and load, and per controller over the whole grid (``per_controller``):
    the metrics over tasks and seeds (means; worst cases as max, or min for the joint-limit
    margin; the MAE's CVaR of the worst 10 % where the grid has >= 3 seeds; failures and
    their rate; cable events summed), and the goals."""
    by: dict[tuple[str, str], list[dict]] = {}
    for r in camp.records:
        by.setdefault((r["controller"], r["load"]), []).append(r)
    seeds = len(camp.spec.seeds)
    table: dict[str, dict[str, dict]] = {}
    for (name, load), rs in by.items():
        table.setdefault(name, {})[load] = _aggregate(rs, seeds)
    per_controller = {
        name: _aggregate([r for r in camp.records if r["controller"] == name], seeds)
        for name in camp.controllers
    }
    return {"table": table, "per_controller": per_controller, "goals": goals(camp, table)}


def goals(camp: Campaign, table: dict[str, dict[str, dict]]) -> dict[str, Any]:
    """The campaign's goals for ``ddmpc-online`` (measured, not asserted)."""
    online = table.get("ddmpc-online")
    singles = [n for n in camp.controllers if n.startswith("ddmpc-") and n.endswith("kg")]
    if online is None:
        return {}
    loads = [f"{p:g}" for p in camp.spec.payloads]
    per_load = {}
    for load in loads:
        rows = {n: table.get(n, {}).get(load) or {} for n in singles}
        cands = {n: r["mae_deg"] for n, r in rows.items() if r.get("mae_deg") is not None}
        best = min(cands, key=cands.get) if cands else None
        mae = (online.get(load) or {}).get("mae_deg")
        per_load[load] = {
            "online_mae_deg": mae,
            "oracle": best,
            "oracle_mae_deg": cands.get(best),
            "ratio": None if mae is None or best is None else mae / cands[best],
        }
    changes = {k: v for k, v in online.items() if "->" in k}
    steps = [v["step_ms_p50"] for v in online.values() if v["step_ms_p50"] is not None]
    ratios = [v["ratio"] for v in per_load.values()]
    maes = [(online.get(load) or {}).get("mae_deg") for load in loads]
    return {
        "stable_everywhere": all(v["failures"] == 0 for v in online.values()),
        "failures": sum(v["failures"] for v in online.values()),
        "per_load": per_load,
        "oracle_in_grid": bool(singles),
        "within_10pct_of_oracle": (
            all(r is not None and r <= 1.10 for r in ratios) if singles else None
        ),
        "worst_ratio": None if None in ratios or not ratios else max(ratios),
        "grid_mean_mae_deg": None if None in maes else float(np.mean(maes)),
        "recovery_s_max": {k: v.get("recovery_s_max") for k, v in changes.items()},
        "step_ms_p50": float(np.median(steps)) if steps else None,
    }


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def held_out_in_grid(camp: Campaign) -> list[str]:
    """The grid's payloads that no dataset was collected at (kg labels), as run."""
    return [f"{p:g}" for p in camp.spec.payloads if float(p) in HELD_OUT]


METRIC_COLUMNS = (
    ("runs", "runs", None),
    ("failure_rate", "fail rate", 2),
    ("mae_deg", "MAE deg", 3),
    ("rmse_deg", "RMSE deg", 3),
    ("max_error_deg", "max deg", 2),
    ("mae_cvar10_deg", "MAE CVaR10 deg", 3),
    ("tool_rmse_mm", "tool RMSE mm", 2),
    ("tool_max_mm", "tool max mm", 1),
    ("settling_s_max", "settle s (max)", 2),
    ("steady_state_deg", "steady deg", 3),
    ("velocity_limit_share", "at u_max", 3),
    ("joint_limit_margin_deg", "stop margin deg", 1),
    ("slack_events", "slack ev", None),
    ("over_tension_events", "over-T ev", None),
    ("step_ms_p50", "step p50 ms", 3),
    ("step_ms_p99", "p99 ms", 3),
    ("step_ms_max", "max ms", 2),
)
"""The per-controller table: summary key, column title, digits (None: an integer)."""


def _cell(row: dict[str, Any], key: str, digits: int | None) -> str:
    value = row.get(key)
    if key == "settling_s_max" and value is None and row.get("unsettled_moves"):
        return f"{row['unsettled_moves']} unsettled"
    if value is None:
        return "n/a"
    return str(int(value)) if digits is None else f"{value:.{digits}f}"


def metrics_table(camp: Campaign, summary: dict[str, Any]) -> list[str]:
    """Markdown lines of the per-controller metrics over the whole grid."""
    threads = next(
        (v["threads"] for v in summary["per_controller"].values() if v.get("threads")), None
    )
    cvar_note = (
        "CVaR10: mean MAE of the worst 10 % of runs (at least the worst one)"
        if len(camp.spec.seeds) >= 3
        else f"CVaR10 n/a: {len(camp.spec.seeds)} seed(s) in this grid, it needs >= 3"
    )
    threads_text = (
        ", ".join(f"{n} {api}" for api, n in threads.items()) + " thread(s)"
        if threads
        else "thread counts unknown"
    )
    lines = [
        "",
        "Per controller over the grid run (tasks, payloads, seeds and load changes): means, "
        f"worst cases as max (stop margin: min); {cvar_note}; settle: time to stay within 5 % "
        "of each step on tasks with dwells (n/a on continuous paths); at u_max: share of steps "
        "with a motor at its velocity limit; slack / over-T ev: cable slack and over-tension "
        "onsets (n/a without tension sensing); step times measured around `Policy.act`, "
        f"{threads_text} per process.",
        "",
        "| controller | " + " | ".join(t for _, t, _ in METRIC_COLUMNS) + " |",
        "|---" * (len(METRIC_COLUMNS) + 1) + "|",
    ]
    for name in camp.controllers:
        row = summary["per_controller"].get(name, {})
        cells = " | ".join(_cell(row, k, d) for k, _, d in METRIC_COLUMNS)
        lines.append(f"| {name} | {cells} |")
    return lines


def markdown(camp: Campaign, summary: dict[str, Any], command: str, goals: bool = True) -> str:
    """The result tables as markdown (what ``--readme`` puts into the README); ``goals``
    adds the goals of ``ddmpc-online`` and its per-payload comparison with the oracle."""
    table, g = summary["table"], summary["goals"] if goals else {}
    loads = [f"{p:g}" for p in camp.spec.payloads]
    changes = [f"{a:g}->{b:g}" for a, b in camp.spec.load_changes]
    s = camp.spec
    expected = camp.timing.get("cells_expected", len(camp.records))
    runs = (
        f"{len(camp.records)} runs"
        if len(camp.records) == expected
        else (f"**{len(camp.records)} of {expected} runs: the campaign is incomplete**")
    )
    stale = camp.timing.get("cells_stale", 0)
    if stale:
        runs += f"; {stale} of them made with other code or settings than today's"
    held = held_out_in_grid(camp)
    changes_text = f", plus the load changes on {CHANGE_TASK}" if s.load_changes else ""
    held_text = f"; held-out payloads in *italics*: {', '.join(held)} kg" if held else ""
    lines = [
        f"Measured with `{command}` ({runs}: {len(s.payloads)} payloads x "
        f"{len(s.seeds)} seeds x tasks {', '.join(s.tasks)}{changes_text}{held_text}). Mean "
        "absolute tracking error, deg, mean over tasks and seeds; `F` = runs that failed "
        "(diverged / joint limit / error).",
        "",
        "| controller | " + " | ".join(
            [*(f"*{x}*" if float(x) in HELD_OUT else x for x in loads),
             *(f"{c} kg" for c in changes), "F", "step ms (median)"]
        ) + " |",
        "|---" * (len(loads) + len(changes) + 3) + "|",
    ]  # fmt: skip
    for name in camp.controllers:
        row = table.get(name, {})
        cells = []
        for load in loads + changes:
            v = row.get(load)
            txt = _fmt(v["mae_deg"]) if v else "-"
            if v and v["failures"]:
                txt += f" ({v['failures']}F)"
            cells.append(txt)
        fails = sum(v["failures"] for v in row.values())
        steps = [v["step_ms_p50"] for v in row.values() if v["step_ms_p50"] is not None]
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {fails} | "
            f"{_fmt(float(np.median(steps)) if steps else None)} |"
        )
    lines += metrics_table(camp, summary)
    if g:
        oracle = (
            f"**{'yes' if g['within_10pct_of_oracle'] else 'no'}** (worst ratio "
            f"{_fmt(g['worst_ratio'], 2)})"
            if g["oracle_in_grid"]
            else "n/a (no single-dataset DDMPC in this grid)"
        )
        lines += [
            "",
            "Goals for `ddmpc-online` (online data selection):",
            "",
            f"- stable in every cell: **{'yes' if g['stable_everywhere'] else 'no'}** "
            f"({g['failures']} failed runs)",
            f"- MAE within 10 % of the oracle (best single dataset) at every payload: {oracle}",
            f"- grid-average MAE <= 0.25 deg: **{_fmt(g['grid_mean_mae_deg'])} deg**",
            "- back under 0.5 deg within 2 s after a load change: "
            + ", ".join(f"{k} kg: **{_fmt(v, 2)} s**" if v is not None else f"{k} kg: **not "
                        "within 2 s**" for k, v in g["recovery_s_max"].items()),
            f"- step (selection + QP) median: **{_fmt(g['step_ms_p50'])} ms** (<= 0.25)",
            "",
            "| payload, kg | online | oracle | oracle dataset | ratio |",
            "|---|---|---|---|---|",
        ]  # fmt: skip
        for load, v in g["per_load"].items():
            lines.append(
                f"| {load} | {_fmt(v['online_mae_deg'])} | {_fmt(v['oracle_mae_deg'])} | "
                f"{v['oracle'] or '-'} | {_fmt(v['ratio'], 2)} |"
            )
    return "\n".join(lines) + "\n"


def write_outputs(camp: Campaign, command: str) -> dict[str, Path]:
    """compare.json, compare.md, compare.csv (one row per cell), compare_heatmap.png and
    compare_load_change.png in ``out``."""
    summary = summarize(camp)
    out = camp.out
    files = {"json": out / "compare.json", "markdown": out / "compare.md"}
    files["csv"] = out / "compare.csv"
    write_text(files["json"], report_json(camp, summary, command))
    write_text(files["markdown"], markdown(camp, summary, command))
    write_text(files["csv"], cells_csv(camp.records))
    files["heatmap"] = plot_heatmap(camp, summary, out / "compare_heatmap.png")
    files["load_change"] = plot_load_changes(camp, out / "compare_load_change.png")
    return files


def report_json(camp: Campaign, summary: dict[str, Any], command: str) -> str:
    """The campaign as JSON: command, spec, PID files, timing, summary and every cell (without
    the load changes' error series, which stay in the cell files)."""
    report = {
        "command": command,
        "spec": asdict(camp.spec),
        "controllers": list(camp.controllers),
        "pid": camp.pid,
        "timing": camp.timing,
        "summary": summary,
        "cells": [{k: v for k, v in r.items() if k != "error_series_deg"} for r in camp.records],
    }
    return json.dumps(report, indent=1)


def campaign_from_report(report: dict[str, Any]) -> tuple[Campaign, dict[str, Any], str]:
    """The inverse of :func:`report_json` (its parsed JSON): the campaign (cells without the
    load changes' error series), its summary and command, for :func:`markdown` to render
    again (``fcra report --docs``)."""

    def tuples(x: Any) -> Any:
        return tuple(tuples(v) for v in x) if isinstance(x, list) else x

    spec = Spec(**{k: tuples(v) for k, v in report["spec"].items()})
    camp = Campaign(spec, tuple(report["controllers"]), report["cells"], report["pid"],
                    Path("."), report["timing"])  # fmt: skip
    return camp, report["summary"], report["command"]


CSV_SKIP = ("error_series_deg", "settling_per_move", "choices", "fingerprint")
"""Cell fields left out of the CSV (series and lists stay in the cell files and the JSON)."""


def cells_csv(records: list[dict]) -> str:
    """One row per cell: every scalar field of the records (``threads`` as ``threads_<api>``;
    empty where a cell has no value, e.g. a failed run or n/a)."""
    rows = []
    for r in records:
        row = {k: v for k, v in r.items() if k not in CSV_SKIP and k != "threads"}
        row |= {f"threads_{k}": v for k, v in (r.get("threads") or {}).items()}
        rows.append(row)
    columns = list(dict.fromkeys(k for row in rows for k in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def plot_heatmap(camp: Campaign, summary: dict, path: Path) -> Path:
    """Controller x payload heatmap of the MAE (log colour scale; grey: every run failed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    table = summary["table"]
    loads = [f"{p:g}" for p in camp.spec.payloads] + [
        f"{a:g}->{b:g}" for a, b in camp.spec.load_changes
    ]
    mae = np.array(
        [
            [(table.get(n, {}).get(x) or {}).get("mae_deg") or np.nan for x in loads]
            for n in camp.controllers
        ]
    )
    label_in = 0.07 * max((len(n) for n in camp.controllers), default=0)  # the longest name
    fig, ax = plt.subplots(
        figsize=(1.6 + label_in + 0.75 * len(loads), 0.9 + 0.42 * len(camp.controllers))
    )
    finite = mae[np.isfinite(mae)]
    norm = LogNorm(vmin=max(finite.min(), 1e-3), vmax=finite.max()) if finite.size else None
    cmap = plt.get_cmap("viridis_r").with_extremes(bad="lightgrey")
    im = ax.imshow(np.ma.masked_invalid(mae), cmap=cmap, norm=norm, aspect="auto")
    for i, n in enumerate(camp.controllers):
        for j, x in enumerate(loads):
            v = table.get(n, {}).get(x) or {}
            if not v:
                continue
            ok = np.isfinite(mae[i, j])
            txt = f"{mae[i, j]:.2f}" if ok else "failed"
            if ok and v.get("failures"):
                txt += f"\n{v['failures']}x"
            dark = ok and norm is not None and norm(mae[i, j]) > 0.5
            ax.text(j, i, txt, ha="center", va="center", fontsize=7, color="w" if dark else "k")
    ax.set_xticks(range(len(loads)), [f"{x}" for x in loads], rotation=45, ha="right")
    ax.set_yticks(range(len(camp.controllers)), camp.controllers)
    held = held_out_in_grid(camp)
    ax.set_xlabel("payload, kg" + (f" (held out: {', '.join(held)})" if held else ""))
    ax.set_title("mean absolute tracking error, deg (Nx: N of its runs failed)")
    fig.colorbar(im, ax=ax, label="MAE, deg")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def plot_load_changes(camp: Campaign, path: Path) -> Path:
    """Joint error (mean over joints) vs time through each load change, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    changes = camp.spec.load_changes
    fig, axes = plt.subplots(1, max(len(changes), 1), figsize=(6.5 * max(len(changes), 1), 3.8))
    axes = np.atleast_1d(axes)
    for ax, (a, b) in zip(axes, changes, strict=False):
        for name in camp.controllers:
            rs = [r for r in camp.records if r["controller"] == name and r.get("change_to") == b
                  and r["payload"] == a and "error_series_deg" in r]  # fmt: skip
            if not rs or (name.startswith("ddmpc-") and name.endswith("kg")):
                continue
            err = np.array(rs[0]["error_series_deg"])
            t = np.arange(len(err)) * rs[0]["dt"]
            ax.semilogy(t, np.maximum(err, 1e-3), lw=1, label=name)
        ax.axvline(CHANGE_TIME, color="k", ls=":", lw=1)
        ax.axhline(RECOVERY_DEG, color="grey", ls="--", lw=0.8)
        ax.set(
            title=f"{CHANGE_TASK}: payload {a:g} -> {b:g} kg at t = {CHANGE_TIME:g} s "
            f"(seed {camp.spec.seeds[0]})",
            xlabel="t, s",
            ylabel="mean |y - y_ref| over joints, deg",
        )
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
