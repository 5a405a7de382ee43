"""`fcra view`: open the twin in the MuJoCo viewer (needs a display).

MuJoCo's viewer on the twin, still or moving through a smooth excitation.
"""

from __future__ import annotations

import argparse
import os
import time

from fcra_sim import SimArm
from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.experiments.twin_report import probe_excitation


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--segments", type=int, default=None, help="number of segments (default 3)")
    p.add_argument("--payload", type=float, default=0.0, help="payload, kg (default 0)")
    p.add_argument(
        "--still", action="store_true", help="just the model (drag it, tweak it); no motion"
    )
    p.add_argument("--seconds", type=float, default=60.0, help="length of the motion, s")
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        return fail(
            args,
            "no display (DISPLAY is not set): headless, use `fcra twin-report` for plots, or "
            "FCRA-v2 with render_mode='rgb_array' for images",
        )
    import mujoco.viewer

    cfg = arm_config_from_args(
        args, **({} if args.segments is None else {"n_segments": args.segments})
    )
    arm = SimArm(cfg, payload=args.payload)
    with arm:
        if args.still:
            mujoco.viewer.launch(arm.model, arm.data)
            return 0
        u = probe_excitation(cfg, duration=args.seconds)
        with mujoco.viewer.launch_passive(arm.model, arm.data) as viewer:
            for ut in u:
                if not viewer.is_running():
                    break
                start = time.perf_counter()
                arm.send_action(ut)
                viewer.sync()
                time.sleep(max(0.0, arm.dt - (time.perf_counter() - start)))
    return 0
