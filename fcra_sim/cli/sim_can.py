"""`fcra sim-can`: serve the twin as the arm's CANopen nodes (drives, joint-encoder board).

Serve the MuJoCo twin on a CAN bus as the arm's CiA 402 drives and joint-encoder board, with the
node ids, scaling and object dictionaries of a hardware config. Each SYNC advances the twin one
control period. Ctrl-C (or --duration) stops. Another process then runs the real-arm path
against it, e.g. `fcra run --arm can --config FILE` with the same file. python-can's `virtual`
interface does not leave its process, so use `udp_multicast` (any machine) or `socketcan` on a
`vcan` device (Linux).
"""

from __future__ import annotations

import argparse
import signal
import time

from fcra_sim.cli import add_command, fail
from fcra_sim.config import add_arm_config_argument, arm_config_from_args
from fcra_sim.hardware import HwConfigError, TwinOnBus, load_hw_config


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, __doc__, run)
    p.add_argument("--config", default=None, metavar="FILE",
                   help="hardware config TOML (default: the shipped twin config)")  # fmt: skip
    p.add_argument("--interface", default=None,
                   help="python-can interface instead of the config's (udp_multicast, "
                   "socketcan)")  # fmt: skip
    p.add_argument("--channel", default=None,
                   help="python-can channel instead of the config's (a multicast group, "
                   "vcan0)")  # fmt: skip
    p.add_argument("--payload", type=float, default=0.0, metavar="KG", help="payload, kg")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many seconds (default: until Ctrl-C)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_arm_config_argument(p)


def run(args: argparse.Namespace) -> int:
    try:
        hw = load_hw_config(args.config)
        changes = {k: v for k in ("interface", "channel") if (v := getattr(args, k)) is not None}
        hw = hw.with_bus(**changes)
        if hw.bus.interface == "virtual":
            raise ValueError(
                "the 'virtual' interface does not leave this process; serve the twin on "
                "--interface udp_multicast (or socketcan on a vcan device)"
            )
        twin = TwinOnBus(hw, payload=args.payload, seed=args.seed, cfg=arm_config_from_args(args))
    except (HwConfigError, ValueError) as exc:
        return fail(args, exc, 1)
    try:
        twin.start()
    except Exception as exc:  # python-can / OS errors opening the interface
        return fail(args, f"cannot open {hw.bus.interface} {hw.bus.channel}: {exc}", 1)
    ids = ", ".join(str(i) for i in hw.node_ids())
    print(f"serving the twin (payload {args.payload} kg) as nodes {ids} on "
          f"{hw.bus.interface} {hw.bus.channel}; Ctrl-C stops", flush=True)  # fmt: skip
    _stop_on_signals()
    start = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - start < args.duration:
            time.sleep(1.0 if args.duration is None else min(1.0, args.duration))
            if not args.quiet:
                states = twin.drive_states()
                enabled = states.count("OPERATION ENABLED")
                print(f"\r{time.monotonic() - start:7.0f} s  SYNC {twin.sync_count:7d}  "
                      f"drives enabled {enabled}/{len(states)}", end="", flush=True)  # fmt: skip
    except KeyboardInterrupt:
        pass
    finally:
        twin.close()
    print(f"\nanswered {twin.sync_count} SYNCs in {time.monotonic() - start:.1f} s", flush=True)
    return 0


def _stop_on_signals() -> None:
    """Ctrl-C (SIGINT) and SIGTERM end the server cleanly, also when it was started from a
    non-interactive shell in the background, where SIGINT arrives ignored."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
