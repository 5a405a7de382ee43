"""The paper's published numbers (Tables II-IV, Sec. V-A) that ``fcra reproduce``'s report
sets beside the twin's (:mod:`fcra_sim.experiments.report`)."""

from __future__ import annotations

PAPER = {
    "samples_per_load": 120_000,
    "repeatability_cycles": 30,
    "dsa_selected_kg": [0.0, 1.0, 2.0],
    "solve_ms": {"pooled": 19.0, "dsa": 4.0},
    "repeatability_mm": {"mean": 2.070, "std": 1.894, "three_sigma": 7.750},
    "repeatability_points_mm": [
        (2.820, 2.132, 9.216),
        (1.428, 1.496, 5.916),
        (1.824, 1.244, 5.556),
        (2.460, 2.640, 10.380),
        (1.816, 1.956, 7.684),
    ],
    "tracking_deg": {
        "pid": [0.561, 0.616, 1.208, 1.893, 2.814],
        "ddmpc": [0.205, 0.612, 0.670, 0.715, 0.502],
        "pid_mean": 1.418,
        "ddmpc_mean": 0.541,
    },
}
"""The paper's numbers: the samples of each load dataset and the cycles of Table III, the
loads the DSA selects for the three probes of Table II (kg), the solve times per step of
Sec. V-A (ms), Table III (mm: mean, std, 3-sigma, average and per point P1..P5) and Table IV
(deg: PID and DDMPC per target TT1..TT5 and their means)."""
