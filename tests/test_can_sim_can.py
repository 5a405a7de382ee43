"""`fcra sim-can` serves the twin to another process; CanArm, and a plain canopen master,
drive it over udp_multicast."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys

import canopen
import numpy as np
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError

from fcra_sim.cli import main
from fcra_sim.hardware import DEFAULT_CONFIG, load_hw_config
from fcra_sim.hardware.bus import open_bus
from fcra_sim.hardware.can_arm import CanArm
from fcra_sim.hardware.od import state_of

pytest.importorskip("msgpack")  # python-can's udp_multicast needs it


LOOSE = {
    "sync_timeout = 0.25": "sync_timeout = 2.0",
    "drive_consumer_time = 1.0": "drive_consumer_time = 5.0",
    "pc_consumer_time = 1.0": "pc_consumer_time = 5.0",
    "max_missed_deadlines = 50": "max_missed_deadlines = 100000",
}
"""Timing limits for two processes on a loaded 2-core machine: this test is about serving
the twin across processes; the timing rules are tested on a simulated clock
(tests/test_can_cia402.py)."""


def _config_on_udp(tmp_path) -> str:
    """The shipped twin config on udp_multicast, on a port of its own, with LOOSE timing."""
    text = DEFAULT_CONFIG.read_text()
    for tight, loose in LOOSE.items():
        assert tight in text, tight
        text = text.replace(tight, loose)
    port = random.randint(20000, 60000)
    text = text.replace('interface = "virtual"', 'interface = "udp_multicast"')
    group = f'channel = "239.74.163.2"\noptions = {{port = {port}}}'
    text = text.replace('channel = "fcra"', group)
    text = text.replace('eds = "', f'eds = "{DEFAULT_CONFIG.parent}/')
    path = tmp_path / "udp.toml"
    path.write_text(text)
    return str(path)


def _serve(config: str) -> subprocess.Popen:
    """``fcra sim-can`` on ``config`` (payload 1 kg, at most 60 s) in another process."""
    return subprocess.Popen(
        [sys.executable, "-m", "fcra_sim.cli", "sim-can", "--config", config, "--quiet",
         "--payload", "1.0", "--duration", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def test_twin_served_to_another_process(tmp_path):
    config = _config_on_udp(tmp_path)
    server = _serve(config)
    try:
        first = server.stdout.readline()
        assert "serving the twin (payload 1.0 kg) as nodes 1, 2, 3, 4, 5, 6, 7, 8, 9, 10" in first
        hw = load_hw_config(config)
        u = np.zeros(9)
        u[0] = 20.0
        with CanArm(hw) as arm:
            for _ in range(25):
                arm.send_action(u)
            obs = arm.get_observation()
        assert obs.time == pytest.approx(25 * 0.02)
        assert obs.motor_angles[0] == pytest.approx(25 * 0.02 * 20.0, rel=0.25)
        assert np.all(np.abs(obs.motor_angles[1:]) < 0.2 * obs.motor_angles[0])
    finally:
        server.send_signal(signal.SIGINT)
        out, _ = server.communicate(timeout=30)
    assert server.returncode == 0
    assert "answered 26 SYNCs" in out  # the first sample and 25 periods


def test_served_twin_is_a_drive_to_a_plain_canopen_master(tmp_path):
    """canopen's own master, not CanArm, across processes: the power-on statusword, a range
    abort, NMT reset node (one boot-up, the object dictionary back to its defaults)."""
    config = _config_on_udp(tmp_path)
    server = _serve(config)
    network = canopen.Network()
    try:
        assert "serving the twin" in server.stdout.readline()
        hw = load_hw_config(config)
        network.bus = open_bus(hw.bus)
        network.connect()
        drive = BaseNode402(1, str(hw.drives.eds))
        network.add_node(drive)
        drive.sdo.RESPONSE_TIMEOUT = 2.0
        assert state_of(drive.sdo[0x6041].raw) == "SWITCH ON DISABLED"
        with pytest.raises(SdoAbortedError) as info:
            drive.sdo[0x605A].raw = 9
        assert info.value.code == 0x06090030
        drive.sdo[0x6083].raw = 5000
        states: list[int] = []
        drive.nmt.add_heartbeat_callback(states.append)
        drive.nmt.state = "RESET"
        assert drive.sdo[0x6083].raw == 100000  # answered after the reset
        assert states == [0]  # one boot-up, then no heartbeat (0x1017 = 0)
    finally:
        network.disconnect()
        server.send_signal(signal.SIGINT)
        server.communicate(timeout=30)
    assert server.returncode == 0


def test_virtual_is_refused_with_a_reason(capsys):
    assert main(["sim-can"]) == 1
    assert "'virtual' interface does not leave this process" in capsys.readouterr().err


def test_a_bad_config_names_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nperiod = -1\n")
    assert main(["sim-can", "--config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "bus.period: must be positive, got -1.0" in err
