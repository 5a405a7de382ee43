"""Test session setup: pick a headless OpenGL backend for MuJoCo rendering.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so the choice has to be
made here, before any test module imports it. Without a display and with ``MUJOCO_GL``
unset, EGL then OSMesa are tried in a subprocess; the first that renders is used. If neither
works, nothing is set and rendering tests skip (they try a renderer first).
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = (
    "import mujoco; m = mujoco.MjModel.from_xml_string("
    "'<mujoco><worldbody><geom size=\"0.1\"/></worldbody></mujoco>'); "
    "r = mujoco.Renderer(m, 8, 8); r.update_scene(mujoco.MjData(m)); r.render()"
)


def _renders(backend: str) -> bool:
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        return False
    return result.returncode == 0


def _choose_gl() -> None:
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules:
        return
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        for backend in ("egl", "osmesa"):
            if _renders(backend):
                os.environ["MUJOCO_GL"] = backend
                return


_choose_gl()
