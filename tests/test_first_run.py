"""What a fresh clone meets first: Gymnasium's check_env with its defaults, headless; the
PID gains shipped with the package and the warning for another arm."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from fcra_sim.config import ArmConfig
from fcra_sim.control.default_gains import DEFAULT_PID_GAINS, gains_arm_mismatch
from fcra_sim.control.policies import load_pid

CHECK_ENV = """
import gymnasium, fcra_sim
from gymnasium.utils.env_checker import check_env
for env_id in ("FCRA-v0", "FCRA-v1", "FCRA-v2"):
    env = gymnasium.make(env_id)
    check_env(env.unwrapped)  # every listed render mode is built and rendered
    print(env_id, env.unwrapped.metadata["render_modes"])
"""


@pytest.mark.skipif("MUJOCO_GL" not in os.environ, reason="no offscreen OpenGL (conftest.py)")
def test_check_env_with_its_defaults_passes_headless():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", CHECK_ENV], env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("['rgb_array']") == 3  # human is not offered without a display


def test_human_rendering_headless_is_refused_by_name(monkeypatch):
    import gymnasium

    from fcra_sim.twin import env

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        assert env.available_render_modes() == ["rgb_array"]
        with pytest.raises(gymnasium.error.Error, match="needs a display"):
            env.FCRAEnv(render_mode="human")
    monkeypatch.setenv("DISPLAY", ":0")
    assert env.available_render_modes() == ["human", "rgb_array"]


def test_the_shipped_gains_load_and_know_their_arm(tmp_path):
    u_max = np.full(9, 200.0)
    pid = load_pid(DEFAULT_PID_GAINS, 0.02, u_max)
    saved = json.loads(DEFAULT_PID_GAINS.read_text())
    assert np.allclose(pid.gains.kp, saved["kp"]) and saved["kp"] > 0
    assert np.array(saved["joint_to_motor"]).shape == (9, 6)
    assert gains_arm_mismatch(DEFAULT_PID_GAINS, ArmConfig()) is None
    assert gains_arm_mismatch(DEFAULT_PID_GAINS, ArmConfig(payload=2.0)) is None  # payload aside
    other = gains_arm_mismatch(DEFAULT_PID_GAINS, ArmConfig(cable_pretension=90.0))
    assert other is not None and "cable_pretension" in other and "fcra tune-pid" in other
    bare = tmp_path / "gains.json"  # a file that records no arm: nothing to compare
    bare.write_text(json.dumps({k: saved[k] for k in ("kp", "ki", "kd", "joint_to_motor")}))
    assert gains_arm_mismatch(bare, ArmConfig(cable_pretension=90.0)) is None
