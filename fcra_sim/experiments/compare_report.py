"""The comparison campaign's report: its summary table, the goals it is measured against, the
markdown and JSON it writes beside the cells, and its figures (the MAE heat map over payload
and controller, the error after a mid-task load change).

Reads a finished (or partial) :class:`~fcra_sim.experiments.compare.Campaign`; runs nothing.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fcra_sim.experiments.compare import (
    CHANGE_TASK,
    CHANGE_TIME,
    HELD_OUT,
    RECOVERY_DEG,
    Campaign,
)
from fcra_sim.storage import save_figure, write_text


def _ok(r: dict) -> bool:
    return r.get("failure") is None and "mae_deg" in r


def summarize(camp: Campaign) -> dict[str, Any]:
    """Per controller and load: mean metrics over tasks and seeds, failures, and the goals."""
    by: dict[tuple[str, str], list[dict]] = {}
    for r in camp.records:
        by.setdefault((r["controller"], r["load"]), []).append(r)
    table: dict[str, dict[str, dict]] = {}
    for (name, load), rs in by.items():
        ok = [r for r in rs if _ok(r)]
        row: dict[str, Any] = {
            "runs": len(rs),
            "failures": sum(r.get("failure") is not None for r in rs),
            "failed_solves": sum(r.get("failed_solves", 0) for r in rs),
        }
        for k in ("mae_deg", "max_error_deg", "final_error_deg", "error_eq16"):
            row[k] = float(np.mean([r[k] for r in ok])) if ok else None
        row["max_error_deg"] = max((r["max_error_deg"] for r in ok), default=None)
        for k in ("step_ms_median", "step_ms_p99"):
            row[k] = float(np.median([r[k] for r in ok])) if ok else None
        if any("recovery_s" in r for r in rs):
            rec = [r.get("recovery_s") for r in rs]
            row["recovery_s_max"] = None if None in rec or not ok else max(rec)
            row["recovered"] = sum(x is not None for x in rec)
        table.setdefault(name, {})[load] = row
    return {"table": table, "goals": goals(camp, table)}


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
    steps = [v["step_ms_median"] for v in online.values() if v["step_ms_median"] is not None]
    ratios = [v["ratio"] for v in per_load.values()]
    maes = [(online.get(load) or {}).get("mae_deg") for load in loads]
    return {
        "stable_everywhere": all(v["failures"] == 0 for v in online.values()),
        "failures": sum(v["failures"] for v in online.values()),
        "per_load": per_load,
        "within_10pct_of_oracle": all(r is not None and r <= 1.10 for r in ratios),
        "worst_ratio": None if None in ratios or not ratios else max(ratios),
        "grid_mean_mae_deg": None if None in maes else float(np.mean(maes)),
        "recovery_s_max": {k: v.get("recovery_s_max") for k, v in changes.items()},
        "step_ms_median": float(np.median(steps)) if steps else None,
    }


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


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
    lines = [
        f"Measured with `{command}` ({runs}: {len(s.payloads)} payloads x "
        f"{len(s.seeds)} seeds x tasks {', '.join(s.tasks)}, plus the load changes on "
        f"{CHANGE_TASK}; held-out payloads in *italics*). Mean absolute tracking error, deg, "
        "mean over tasks and seeds; `F` = runs that failed (diverged / joint limit / error).",
        "",
        "| controller | " + " | ".join(f"*{x}*" if float(x) in HELD_OUT else x for x in loads)
        + " | " + " | ".join(f"{c} kg" for c in changes) + " | F | step ms (median) |",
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
        steps = [v["step_ms_median"] for v in row.values() if v["step_ms_median"] is not None]
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {fails} | "
            f"{_fmt(float(np.median(steps)) if steps else None)} |"
        )
    if g:
        lines += [
            "",
            "Goals for `ddmpc-online` (online data selection):",
            "",
            f"- stable in every cell: **{'yes' if g['stable_everywhere'] else 'no'}** "
            f"({g['failures']} failed runs)",
            f"- MAE within 10 % of the oracle (best single dataset) at every payload: "
            f"**{'yes' if g['within_10pct_of_oracle'] else 'no'}** (worst ratio "
            f"{_fmt(g['worst_ratio'], 2)})",
            f"- grid-average MAE <= 0.25 deg: **{_fmt(g['grid_mean_mae_deg'])} deg**",
            "- back under 0.5 deg within 2 s after a load change: "
            + ", ".join(f"{k} kg: **{_fmt(v, 2)} s**" if v is not None else f"{k} kg: **not "
                        "within 2 s**" for k, v in g["recovery_s_max"].items()),
            f"- step (selection + QP) median: **{_fmt(g['step_ms_median'])} ms** (<= 0.25)",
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
    """compare.json, compare.md, compare_heatmap.png and compare_load_change.png in ``out``."""
    summary = summarize(camp)
    out = camp.out
    files = {"json": out / "compare.json", "markdown": out / "compare.md"}
    write_text(files["json"], report_json(camp, summary, command))
    write_text(files["markdown"], markdown(camp, summary, command))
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
    fig, ax = plt.subplots(figsize=(1.6 + 0.75 * len(loads), 0.9 + 0.42 * len(camp.controllers)))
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
    ax.set_xlabel("payload, kg (held out: 0.25, 0.75, 1.25, 1.75, 2.25)")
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
