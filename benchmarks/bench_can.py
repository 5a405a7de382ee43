"""The real-arm path against independent CiA 402 drives, on wall-clock time (issue 11).

Drives: ``tests/cia402_drives.py`` (canopen LocalNodes with the standard state machine,
heartbeat producer 0 after power-on, vendor-like EDS with 4 RPDOs / 4 TPDOs, TPDO COB-IDs
with bit 30 required, 0x6007 = 0 after power-on), 9 drives and the encoder board in this
process on python-can's ``virtual`` bus, the real-arm timing of docs/hardware.md (consumers
250 ms both ways). Measured:

1. connect success rate over ``CONNECTS`` connects (each on freshly powered drives);
2. PC silence to every drive stopped: the PC's watchdog (and heartbeat) stops with the
   drives at 30 rad/s; from the PC's last heartbeat each drive heard to the moment every
   drive's velocity is 0 (polled each ms);
3. a dry run: every drive still SWITCH ON DISABLED, no controlword received;
4. ``send_action`` returns what the drives received: 9 drives x 150 periods, mixed gears
   and directions in rpm units; mismatches counted bit-exactly;
5. a drive's own stop (issue 24): at 10 rad/s, drive 24's quick-stop input opens and
   closes at once, and the loop goes on calling ``send_action`` every period for 0.5 s;
   from the input to the arm's latched fault, and at the end that drive's state, the
   drives in OPERATION ENABLED, the enable-operation controlwords it received;
6. a refused connect: drive 27's quick-stop input open from power-on; the states, torque
   and heartbeat consumers of the other drives after the error.

Run: ``.venv/bin/python benchmarks/bench_can.py`` (writes benchmarks/results/can.json).

``--part timing`` (writes benchmarks/results/can_timing.json) times the loop against the
twin instead: ``CanArm`` with the shipped twin config (``load_hw_config()``) on ``virtual``,
the twin in this process; then the same with ``fcra sim-can`` serving the twin from another
process over python-can's ``udp_multicast`` on loopback. A listener bus of this process
records every frame with its bus timestamp. Each run: the ``connect()`` time,
``PERIODS`` periods at 50 Hz (the period between ``send_action`` returns, the calls late for
their SYNC slot, SYNC to the last of the sample's TPDOs), then an EMCY of drive
``FAULT_NODE`` (``TwinOnBus.fault`` in one process; across processes the benchmark sends the
same EMCY frame, the server having no fault command) and from the arm's stop decision to the
last drive's zero target velocity on the bus. The machine is shared and not real-time: the
figures depend on its load, recorded at the start and the end.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cia402_drives import BOARD_ID, DRIVE_IDS, Behaviour, DriveRack, real_arm_config, vendor_eds

from fcra_sim import storage
from fcra_sim.arm import ArmError
from fcra_sim.hardware import DEFAULT_CONFIG, HwConfig, TwinOnBus, load_hw_config
from fcra_sim.hardware.bus import open_bus
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.hw_config import PACKAGE_DIR
from fcra_sim.hardware.timebase import SYSTEM_TIME
from fcra_sim.parallel import machine

CONNECTS = 20
SILENCES = 5
OWN_STOPS = 10
PERIODS = 500
FAULT_NODE = 5
SYNC_COB_ID = 0x80
RESULTS = Path(__file__).parent / "results"


def config(eds: Path, **drives) -> HwConfig:
    """The independent drives' real-arm config; deadlines never stop a benchmark."""
    return real_arm_config(eds, max_missed_deadlines=1000, **drives)


def rack(hw: HwConfig) -> DriveRack:
    strict = {i: Behaviour(require_no_rtr=True) for i in DRIVE_IDS}
    return DriveRack(
        hw.bus.channel, DRIVE_IDS, hw.drives.eds, SYSTEM_TIME,
        board=(BOARD_ID, hw.joint_encoders.eds), behaviours=strict,
    )  # fmt: skip


def connects(eds: Path) -> dict:
    ok, errors, seconds = 0, [], []
    for _ in range(CONNECTS):
        hw = config(eds)
        with rack(hw):
            arm = CanArm(hw)
            t = time.perf_counter()
            try:
                arm.connect()
                seconds.append(time.perf_counter() - t)
                for _ in range(10):
                    arm.send_action(np.zeros(9))
                ok += 1
            except ArmError as e:
                errors.append(str(e))
            finally:
                arm.disconnect()
    return {"connects": CONNECTS, "succeeded": ok, "errors": errors,
            "connect_s_median": float(np.median(seconds)) if seconds else None}  # fmt: skip


def silences(eds: Path) -> dict:
    stops = []
    for _ in range(SILENCES):
        hw = config(eds)
        with rack(hw) as drives, CanArm(hw) as arm:
            for _ in range(10):
                arm.send_action(np.full(9, 30.0))
            arm.watchdog.stop()  # the PC process dies: no heartbeat, no commands
            silent = time.monotonic()
            while any(d.velocity() for d in drives.drives.values()):
                if time.monotonic() - silent > 3.0:
                    raise RuntimeError("drives did not stop within 3 s of the PC going silent")
                time.sleep(0.001)
            stopped = time.monotonic()
            beat = max(d.last_heard(hw.heartbeat.pc_node_id) for d in drives.drives.values())
            stops.append(stopped - beat)
            states = drives.states()
    return {"trials": SILENCES, "last_pc_heartbeat_to_all_stopped_s": stops,
            "median_s": float(np.median(stops)), "max_s": float(np.max(stops)),
            "states_after": states}  # fmt: skip


def dry_run(eds: Path) -> dict:
    hw = config(eds)
    with rack(hw) as drives:
        with CanArm(hw, dry_run=True) as arm:
            for _ in range(50):
                arm.send_action(np.full(9, 50.0))
        return {
            "states_after_disconnect": drives.states(),
            "controlwords_received": [d.controlword for d in drives.drives.values()],
            "torque_on": [d.torque for d in drives.drives.values()],
        }


def bit_exact(eds: Path) -> dict:
    hw = config(
        eds, gear_ratio=(1, 2, 3, 1, 2, 3, 1, 2, 3), direction=(1, -1, 1, -1, 1, -1, 1, 1, -1)
    )
    rng = np.random.default_rng(0)
    scale = hw.drives.velocity_units_per_rad_s()
    mismatches = 0
    with rack(hw) as drives, CanArm(hw) as arm:
        for _ in range(150):
            sent = arm.send_action(rng.uniform(-20, 20, 9))
            time.sleep(0.002)  # the RPDOs reach the drives' receive thread
            got = np.array([d.received[-1][1] for d in drives.drives.values()])
            mismatches += int(np.sum(np.round(sent * scale) != got))
            mismatches += int(np.sum(sent != got / scale))
    return {"values": 150 * 9, "mismatches": mismatches}


def own_stops(eds: Path) -> dict:
    latch, states, enabled, enables = [], [], [], []
    for _ in range(OWN_STOPS):
        hw = config(eds)
        with rack(hw) as drives, CanArm(hw) as arm:
            for _ in range(10):
                arm.send_action(np.full(9, 10.0))
            drive, mark = drives[24], len(drives[24].controlwords)
            t0 = time.time()
            drive.quick_stop_input(True)
            drive.quick_stop_input(False)
            while time.time() - t0 < 0.5:  # the loop carries on, refused or not
                try:
                    arm.send_action(np.full(9, 10.0))
                except ArmError:
                    time.sleep(arm.dt)
            latch.append(arm.fault_time - t0 if arm.fault else None)
            states.append(drive.state)
            enabled.append(drives.states().count("OPERATION ENABLED"))
            enables.append(sum(cw & 0x0F == 0x0F for _, cw in drive.controlwords[mark:]))
    done = [t for t in latch if t is not None]
    return {"trials": OWN_STOPS, "input_to_latched_s": latch,
            "median_s": float(np.median(done)) if done else None,
            "max_s": float(np.max(done)) if done else None,
            "stopped_drive_state_after_0_5_s": states,
            "drives_enabled_after_0_5_s": enabled,
            "enable_operation_received_after_input": enables}  # fmt: skip


def refused_connect(eds: Path) -> dict:
    hw = config(eds)
    with rack(hw) as drives:
        drives[27].quick_stop_input(True)
        try:
            CanArm(hw).connect()
            error = None
        except ArmError as e:
            error = str(e)
        others = [d for i, d in drives.drives.items() if i != 27]
        return {
            "error": error,
            "others_states": [d.state for d in others],
            "others_torque_on": [d.torque for d in others],
            "others_heartbeat_consumer": [d._get(0x1016, 1) for d in others],
        }


def drives_part() -> None:
    """Items 1-6 of the module docstring, to benchmarks/results/can.json."""
    with tempfile.TemporaryDirectory() as tmp:
        eds = vendor_eds(PACKAGE_DIR / "fcra_drive.eds", Path(tmp) / "vendor.eds")
        results = {
            "machine": machine(),
            "load_average_1min": os.getloadavg()[0],
            "connect": connects(eds),
            "pc_silence": silences(eds),
            "dry_run": dry_run(eds),
            "send_action_bit_exact": bit_exact(eds),
            "own_stop": own_stops(eds),
            "refused_connect": refused_connect(eds),
        }
    out = RESULTS / "can.json"
    out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))


# -- --part timing --------------------------------------------------------------------------
def loop_timing(hw: HwConfig, fault: Callable[[can.BusABC], None]) -> dict:
    """Connect a ``CanArm`` on ``hw``'s bus (the twin already serving there), run
    :data:`PERIODS` periods at motor 1 = 5 rad/s, then ``fault(bus)`` (an EMCY of
    :data:`FAULT_NODE`) and wait for the arm's stop. Times in ms unless named ``_s``; the
    SYNC, TPDO and target-velocity frames as a listener bus of this process received them,
    at their bus timestamps (``time.time()`` clock, the clock of ``CanArm.fault_time``)."""
    bus = open_bus(hw.bus)
    reader = can.BufferedReader()
    notifier = can.Notifier(bus, [reader])
    try:
        arm = CanArm(hw)
        t = time.perf_counter()
        arm.connect()
        connect_s = time.perf_counter() - t
        try:
            u = np.zeros(hw.n_motors)
            u[0] = 5.0
            loop_start, returns = time.time(), []
            for _ in range(PERIODS):
                arm.send_action(u)
                returns.append(time.monotonic())
            late = arm.late_calls
            fault(bus)
            wait_for_stop(arm)
            stop, reason = arm.fault_time, arm.fault
            # the sample: the TPDOs sent on every SYNC (transmission type 1)
            sample_ids = {m.cob_id for n in (*arm.drives, arm.board) for m in n.tpdo.map.values()
                          if m.enabled and m.trans_type == 1}  # fmt: skip
            target_ids = {n.rpdo[1].cob_id for n in arm.drives}
        finally:
            arm.disconnect()
    finally:
        notifier.stop()
        bus.shutdown()
    frames = []
    while (msg := reader.get_message(timeout=0)) is not None:
        frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
    period = np.diff(returns) * 1e3
    answer = sync_to_sample(frames, sample_ids, loop_start, stop)
    zeros = [next((t for t, i, d in frames if i == cob and t >= stop and not any(d)), None)
             for cob in sorted(target_ids)]  # fmt: skip
    return {
        "connect_s": connect_s,
        "periods": PERIODS,
        "period_ms": {"median": float(np.median(period)), "p99": float(np.percentile(period, 99)),
                      "max": float(np.max(period))},
        "late_calls": late,
        "sync_to_sample_ms": {
            "samples": len(answer), "tpdos_per_sample": len(sample_ids),
            "median": float(np.median(answer)), "p99": float(np.percentile(answer, 99)),
        },
        "stop_reason": reason,
        "stop_to_last_zero_ms": None if None in zeros else (max(zeros) - stop) * 1e3,
        "drives_zeroed": sum(z is not None for z in zeros),
    }  # fmt: skip


def wait_for_stop(arm: CanArm, timeout: float = 2.0) -> None:
    """Until ``arm`` has latched its fault (at most ``timeout`` s), then 0.1 s for its zero
    commands to reach the listener."""
    waited = time.monotonic()
    while arm.fault is None:
        if time.monotonic() - waited > timeout:
            raise RuntimeError(f"CanArm did not stop within {timeout} s of the EMCY")
        time.sleep(0.001)
    time.sleep(0.1)


def sync_to_sample(frames: list[tuple[float, int, bytes]], sample_ids: set[int],
                   start: float, end: float) -> np.ndarray:  # fmt: skip
    """[k] ms from each SYNC sent in ``[start, end)`` (s, bus timestamps) to the last of the
    ``sample_ids`` TPDOs before the next SYNC, for the SYNCs answered by all of them."""
    answers, sync, seen, last = [], None, set(), 0.0
    for t, cob, _ in [*frames, (np.inf, SYNC_COB_ID, b"")]:
        if cob == SYNC_COB_ID:
            if sync is not None and seen == sample_ids:
                answers.append((last - sync) * 1e3)
            sync, seen = (t if start <= t < end else None), set()
        elif cob in sample_ids and sync is not None:
            seen.add(cob)
            last = t
    return np.array(answers)


def send_emcy(bus: can.BusABC) -> None:
    """Drive :data:`FAULT_NODE`'s EMCY 0x2310 (over-current; error register: generic,
    current) as the drive sends it (CiA 301: code, register, 5 bytes)."""
    data = struct.pack("<HB5x", 0x2310, 0x03)
    bus.send(can.Message(arbitration_id=0x80 + FAULT_NODE, data=data, is_extended_id=False))


def in_process() -> dict:
    hw = load_hw_config()
    with TwinOnBus(hw, seed=0) as twin:
        return loop_timing(hw, lambda bus: twin.fault(FAULT_NODE))


@contextlib.contextmanager
def served_twin(config: Path) -> Iterator[str]:
    """``fcra sim-can --config config`` in another process for the ``with`` block; yields
    its first line; the process ends (SIGTERM, else SIGKILL) however the block ends."""
    server = subprocess.Popen(
        [sys.executable, "-m", "fcra_sim.cli", "sim-can", "--config", str(config), "--quiet",
         "--duration", "300"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        first = server.stdout.readline()
        if "serving the twin" not in first:
            server.wait(timeout=30)
            raise RuntimeError(f"fcra sim-can did not serve: {first}{server.stdout.read()}")
        yield first.strip()
    finally:
        server.terminate()
        try:
            server.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.communicate()


def across_processes() -> dict:
    """:func:`loop_timing` against ``fcra sim-can`` in another process: the shipped twin
    config on udp_multicast (a group and a port of its own); ``{"error": ...}`` where that
    interface does not work here."""
    raw = storage.read_document(DEFAULT_CONFIG, "hardware config")
    port = random.randint(20000, 60000)
    raw["bus"] |= {"interface": "udp_multicast", "channel": "239.74.163.3",
                   "options": {"port": port}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "udp.toml"
        config.write_text(tomli_w.dumps(raw))
        hw = load_hw_config(config)
        try:
            open_bus(hw.bus).shutdown()
        except Exception as e:  # python-can / OS errors opening the interface
            return {"error": f"cannot open udp_multicast {hw.bus.channel}:{port}: {e!r}"}
        with served_twin(config) as first:
            return {"server": first, "bus": f"udp_multicast {hw.bus.channel} port {port}",
                    **loop_timing(hw, send_emcy)}  # fmt: skip


def timing_part() -> None:
    """The ``--part timing`` of the module docstring, to benchmarks/results/can_timing.json."""
    load_start = os.getloadavg()
    results = {
        "machine": machine(),
        "loadavg_start": load_start,
        "config": DEFAULT_CONFIG.name,
        "in_process": in_process(),
        "across_processes": across_processes(),
        "loadavg_end": os.getloadavg(),
    }  # fmt: skip
    storage.write_json(RESULTS / "can_timing.json", results)
    print(json.dumps(results, indent=2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("drives", "timing"), default="drives",
                        help="drives: the independent CiA 402 drives (can.json, default); "
                        "timing: the loop against the twin (can_timing.json)")  # fmt: skip
    if parser.parse_args().part == "drives":
        drives_part()
    else:
        timing_part()


if __name__ == "__main__":
    main()
