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
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cia402_drives import BOARD_ID, DRIVE_IDS, Behaviour, DriveRack, real_arm_config, vendor_eds

from fcra_sim.arm import ArmError
from fcra_sim.hardware import HwConfig
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.hw_config import PACKAGE_DIR
from fcra_sim.hardware.timebase import SYSTEM_TIME

CONNECTS = 20
SILENCES = 5
OWN_STOPS = 10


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


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        eds = vendor_eds(PACKAGE_DIR / "fcra_drive.eds", Path(tmp) / "vendor.eds")
        results = {
            "machine": f"{platform.processor() or platform.machine()}, load "
            f"{os.getloadavg()[0]:.1f}",
            "connect": connects(eds),
            "pc_silence": silences(eds),
            "dry_run": dry_run(eds),
            "send_action_bit_exact": bit_exact(eds),
            "own_stop": own_stops(eds),
            "refused_connect": refused_connect(eds),
        }
    out = Path(__file__).parent / "results" / "can.json"
    out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
