"""The Gymnasium environment of the FCRA twin, :class:`FCRAEnv`: joint-space goal reaching,
in the versions ``FCRA-v0``, ``FCRA-v1`` and ``FCRA-v2`` (:data:`~fcra_sim.twin.env_parts.
VERSIONS`; v1 and v2 are designed for reinforcement learning)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np

from fcra_sim.arm import ArmError, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.twin.env_parts import VERSIONS, EnvVersion, StepTotals
from fcra_sim.twin.kernels import goal_error, unit_clip
from fcra_sim.twin.sim_arm import SimArm

DEFAULT_CAMERA_CONFIG: dict[str, Any] = {
    "lookat": (0.06, 0.0, -0.03),
    "distance": 0.8,
    "azimuth": 135.0,
    "elevation": -25.0,
}
"""Free camera of the ``rgb_array`` and ``human`` views: lookat (m), distance (m), angles (deg)."""


RENDER_MODES = ["human", "rgb_array"]
"""Every render mode of the envs; ``human`` needs a display (:func:`available_render_modes`)."""


class FCRAEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    r"""Drive the flexible cable-driven arm's joints to a goal: one version of the task.

    ## Description
    The twin (:class:`fcra_sim.SimArm`) is an n-segment arm (default n = 3) of universal
    joints, each bent by three tension-only, pretensioned, elastic cables with friction,
    pulled by 3n leadscrew motors at the base. Cables of distal joints run through the guide
    holes of the proximal ones, so every motor moves several joints (coupling), and the
    payload at the tip (0 to 2.5 kg) changes the dynamics. An episode asks for one goal
    vector of the 2n joint angles; the twin runs at 50 Hz.

    A version (:class:`~fcra_sim.twin.env_parts.EnvVersion`) is the composition of four
    parts, whose docstrings are this manual's sections: the task
    (:class:`~fcra_sim.twin.env_parts.Task`), the control (what an action commands), the
    observation and the reward (:mod:`fcra_sim.twin.env_parts`). The registered ones:

    | id        | control                 | observation                  | reward          | steps |
    |-----------|-------------------------|------------------------------|-----------------|-------|
    | `FCRA-v0` | `MotorVelocities` (3n)  | `MotorGoalObservation` (7n)  | `PenaltyReward` | 500   |
    | `FCRA-v1` | `JointTargets` (2n)     | `JointGoalObservation` (11n) | `ShapedReward`  | 250   |
    | `FCRA-v2` | `JointTargets`, 5 holds | `JointGoalObservation` (11n) | `ShapedReward`  | 50    |

    ``FCRA-v0``'s task ends at the goal and at a joint limit, the others' at neither.

    ## Action Space
    ``Box(-1, 1, (m,), float32)``, the control's: values outside [-1, 1] are clipped, and
    one step holds the action for the control's ``action_repeat`` periods of 20 ms (1, or 5
    for ``FCRA-v2``, which decides at 10 Hz while the loop and the twin run at 50 Hz).

    ## Observation Space
    The observation part's, read after the step's last period and clipped to its bounds.

    ## Rewards
    The reward part's: the sum of its terms, each in ``info``; over several periods
    ``reward_tracking`` (and ``ShapedReward``'s ``reward_limit``) are the means of their
    per-period values over the periods run. ``info`` also holds ``tracking_error`` (rad),
    ``max_joint_error`` (rad), ``goal_reached`` and ``is_success`` (every joint within
    ``goal_tolerance`` for the last ``hold_steps`` periods), ``joint_limit``, ``diverged``,
    ``payload`` (kg), ``time`` (s) and ``true_joint_angles`` ([2n] rad), after the step's last
    period. The twin itself is ``env.unwrapped.arm`` (a :class:`~fcra_sim.SimArm`: model,
    data, end effector, cable tensions); the episode's goal is ``env.unwrapped.goal``.

    ## Starting State
    The straight home pose with the motors at zero velocity, settled under gravity with the
    episode's payload (the arm sags slightly; time restarts at 0); the previous action is
    zero. The goal is drawn uniformly from ``[-goal_range, goal_range]^{2n}`` (default 20 deg
    per joint) unless ``options["goal"]`` gives it. The payload is ``payload`` kg, or drawn
    uniformly from ``payload_range`` when that is given, unless ``options["payload"]`` gives
    it. Sensor noise is seeded from the environment's generator, so ``reset(seed=s)``
    reproduces an episode exactly.

    ## Episode End
    ### Termination
    - goal reached and held (``terminate_on_goal``, ``FCRA-v0``): every true joint angle
      within ``goal_tolerance`` (1 deg) of its goal for ``hold_steps`` (25, 0.5 s)
      consecutive periods;
    - a joint at its limit (``terminate_on_limit``, ``FCRA-v0``): some
      ``|beta_i| >= joint_range - limit_margin`` (49 deg by default);
    - the simulation diverged (:class:`~fcra_sim.SimArm` raised ``ArmError``, e.g. every
      cable pulled hard into the slider end stops), in every version: the step stops at that
      period, the reward part's penalty is paid, ``info["diverged"]`` is True, the
      observation repeats the last valid one, and a warning is logged; ``step`` does not
      raise. ``reset()`` to go on.

    ``FCRA-v1`` and ``FCRA-v2`` end neither at the goal (it has to be held) nor near a limit
    (``reward_limit`` says so smoothly), so ending early is never a way out of the negative
    rewards.

    ### Truncation
    By the ``TimeLimit`` wrapper of ``gymnasium.make``: 500 steps (10 s) for ``FCRA-v0``,
    250 (5 s) for ``FCRA-v1``, 50 (250 periods, 5 s) for ``FCRA-v2``.

    ## Arguments
    ```python
    import gymnasium, fcra_sim
    env = gymnasium.make("FCRA-v0", payload=0.5, goal_range=0.2)
    env = gymnasium.make("FCRA-v2", payload_range=(0.0, 2.5))
    ```

    | Parameter            | Default       | Description                                        |
    |----------------------|---------------|----------------------------------------------------|
    | `version`            | `"FCRA-v0"`   | an id of `VERSIONS`, or an `EnvVersion`            |
    | `cfg`                | `ArmConfig()` | the arm (segments, cables, sensors, timing)        |
    | `arm_config`         | None          | TOML arm file instead of `cfg` (`fcra calibrate`)  |
    | `render_mode`        | None          | "rgb_array" (headless) or "human" (real-time window) |
    | `width`, `height`    | 480, 480      | rgb_array image size, px (at most 1280 x 960)      |
    | `camera`             | None          | a camera of the model ("side"); None: free camera  |
    | `camera_config`      | None          | free camera; None: `DEFAULT_CAMERA_CONFIG`         |
    | `**settings`         |               | any setting of the version's parts, by name        |

    The settings of the parts (defaults in their dataclasses): the task's ``payload`` (kg),
    ``payload_range`` ((low, high) kg), ``goal_range``, ``goal_tolerance``, ``limit_margin``
    (rad), ``hold_steps``, ``terminate_on_goal``, ``terminate_on_limit``; the control's
    ``action_repeat`` and, for joint targets, ``loop_gain`` (1/s) and ``joint_speed``
    (rad/s); the reward's weights and penalties (``tracking_weight``, ``action_weight``,
    ``limit_penalty``; or ``tracking_weight``, ``smoothness_weight``, ``limit_weight``,
    ``limit_band`` in rad, ``diverged_penalty``). A name no part of the version has is a
    ``TypeError`` that lists them.

    Headless ``rgb_array`` rendering needs an offscreen OpenGL backend chosen before
    ``mujoco`` is first imported: ``MUJOCO_GL=egl`` (GPU or Mesa EGL) or ``MUJOCO_GL=osmesa``.
    ``human`` opens a passive MuJoCo viewer, paced at real time, and needs a display; an
    instance lists it in ``metadata["render_modes"]`` only where there is one, so
    ``gymnasium.utils.env_checker.check_env`` passes headless with its defaults.

    ## Version History
    * v2: each target held for 5 periods (10 Hz decisions), the reward terms accumulated
      over them, a 50-step time limit; the learning baseline (TD3) is
      ``benchmarks/bench_rl.py``.
    * v1: joint targets of a low-level joint loop through the geometric cable map (2n
      actions instead of 3n motor velocities); observations with joint velocity estimates,
      the goal error, the previous action and normalized slider positions; smooth limit and
      target-change terms instead of the -500 limit penalty and the action term; no
      termination at the goal or at a joint limit; 250-step time limit.
    * v0: first version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": RENDER_MODES, "render_fps": 50}

    def __init__(
        self,
        version: str | EnvVersion = "FCRA-v0",
        cfg: ArmConfig | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera: str | None = None,
        camera_config: dict[str, Any] | None = None,
        arm_config: str | Path | None = None,
        **settings: Any,
    ):
        if isinstance(version, str):
            if version not in VERSIONS:
                raise ValueError(f"version must be one of {sorted(VERSIONS)}, got {version!r}")
            version = VERSIONS[version]
        if cfg is not None and arm_config is not None:
            raise ValueError("give cfg or arm_config (a TOML arm file), not both")
        self.cfg = cfg or (ArmConfig.from_toml(arm_config) if arm_config else ArmConfig())
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}")
        if render_mode == "human" and not _has_display():
            raise gymnasium.error.Error(
                "render_mode='human' opens a MuJoCo viewer window and needs a display "
                "(DISPLAY/WAYLAND_DISPLAY is unset); use render_mode='rgb_array' headless"
            )
        self.version = version.configured(**settings)
        self.task, self.control = self.version.task, self.version.control
        self.observer, self.reward = self.version.observation, self.version.reward
        self.task.bind(self.cfg)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.camera_config = dict(camera_config or DEFAULT_CAMERA_CONFIG)

        self.arm = SimArm(self.cfg, payload=self.task.payload)
        self.arm.connect()
        self.dt = self.arm.dt
        self.action_space = self.control.bind(self.cfg, self.arm.u_max, self.task)
        self.observation_space = self.observer.bind(self.cfg, self.dt)
        self.reward.bind(self.cfg, self.task)
        self.metadata = {
            **self.metadata,
            "render_modes": available_render_modes(),
            "render_fps": round(1.0 / (self.dt * self.control.action_repeat)),
        }

        nj = self.arm.n_joints
        self._goal = np.zeros(nj)
        self._held = 0
        self._prev_action = np.zeros(self.action_space.shape)
        self._joints = np.zeros(nj)  # the last reading's measured joint angles, rad
        self._last = (np.zeros(self.observation_space.shape), np.zeros(nj))
        self._renderer: mujoco.Renderer | None = None
        self._free_camera = mujoco.MjvCamera()
        self._set_free_camera(self._free_camera)
        self._viewer: Any = None
        self._last_frame_time = 0.0

    # -- gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Home pose, settled, with a new goal and payload.

        Args:
            seed: reseeds the environment's generator (goal, payload draw, sensor noise).
            options: ``{"payload": kg, "goal": [2n] rad}``, both optional, for this episode.
        """
        super().reset(seed=seed)
        options = options or {}
        task = self.task
        payload = options.get("payload")
        if payload is None:
            payload = (
                task.payload
                if task.payload_range is None
                else float(self.np_random.uniform(*task.payload_range))
            )
        goal = options.get("goal")
        if goal is None:
            goal = self.np_random.uniform(-task.goal_range, task.goal_range, self.arm.n_joints)
        self._goal = self._checked_goal(goal)
        noise_seed = int(self.np_random.integers(2**32))
        reading = self.arm.reset(payload=float(payload), seed=noise_seed)
        self._prev_action = np.zeros(self.action_space.shape)
        self._joints = reading.joint_angles
        obs = self._vector(reading, reading.joint_angles)
        self._held = 0
        if self.render_mode == "human":
            self.render()
        beta = self.arm.true_joint_angles()
        self._last = (obs, beta)
        info = self._info(beta.copy(), *self._measure(beta), dict.fromkeys(self.reward.TERMS, 0.0))
        return obs.copy(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for ``action_repeat`` control periods of 20 ms (fewer if the
        simulation diverges). Only the last period's observation is built (the intermediate
        ones would be discarded)."""
        a = self._clipped_action(action)
        previous_action, self._prev_action = self._prev_action, a
        setpoint = self.control.setpoint(a)
        tracking = limit = 0.0
        periods = 0
        diverged = hit_limit = False
        reading = previous = None
        for _ in range(self.control.action_repeat):
            try:
                self.arm.send_action(self.control.command(setpoint, self._joints))
            except ArmError as err:
                if not self.arm.connected:
                    raise
                gymnasium.logger.warn(f"{self.version.name}: {err}; episode terminated")
                diverged = True
                break
            reading = self.arm.get_observation()
            previous, self._joints = self._joints, reading.joint_angles
            beta = self.arm.true_joint_angles()
            distance, worst, at_limit, over = goal_error(
                beta, self._goal, self.task.limit, self.reward.band_start
            )
            tracking += distance
            limit += self.reward.limit_cost(over)
            hit_limit = hit_limit or at_limit
            self._held = self._held + 1 if worst < self.task.goal_tolerance else 0
            periods += 1
            if self.render_mode == "human":
                self.render()
        ran = reading is not None  # a period ran, so the action acted
        if ran:
            self._last = (self._vector(reading, previous), beta)
        else:  # the first period diverged: the state the step started from
            distance, worst, at_limit = self._measure(self._last[1])
        obs, beta = self._last
        if diverged:  # the period that diverged counts with the last valid state's error
            tracking += distance
            periods += 1
        totals = StepTotals(tracking, limit, hit_limit, periods, ran, diverged, a, previous_action)
        rewards = self.reward.terms(totals)
        reached = self._held >= self.task.hold_steps
        terminated = (
            diverged
            or (reached and self.task.terminate_on_goal)
            or (hit_limit and self.task.terminate_on_limit)
        )
        info = self._info(
            beta.copy() if diverged else beta, distance, worst, at_limit, rewards, diverged
        )
        return obs.copy(), sum(rewards.values()), terminated, False, info

    def render(self) -> np.ndarray | None:
        """An [height, width, 3] uint8 image ("rgb_array"), or a viewer frame ("human")."""
        if self.render_mode == "rgb_array":
            return self._render_rgb()
        if self.render_mode == "human":
            self._render_human()
        return None

    def close(self) -> None:
        """Release the renderer, the viewer and the twin. Safe to call twice."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.arm.disconnect()

    # -- helpers -------------------------------------------------------------------------
    @property
    def goal(self) -> np.ndarray:
        """[2n] goal joint angles of the episode, rad (a copy)."""
        return self._goal.copy()

    def _checked_goal(self, goal: Any) -> np.ndarray:
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (self.arm.n_joints,) or not np.all(np.isfinite(goal)):
            raise ValueError(
                f"goal must be {self.arm.n_joints} finite joint angles (rad), got {goal!r}"
            )
        if np.any(np.abs(goal) >= self.task.limit):
            raise ValueError(
                f"goal must lie within +-{self.task.limit:.4f} rad of home, got {goal}"
            )
        return goal.copy()

    def _vector(self, reading: Observation, previous: np.ndarray) -> np.ndarray:
        """The observation of ``reading``, whose period started at the measured joint angles
        ``previous`` [2n] rad."""
        return self.observer.vector(reading, previous, self._goal, self._prev_action)

    def _clipped_action(self, action: Any) -> np.ndarray:
        """``action`` as floats clipped to [-1, 1]; ValueError on a wrong shape or a NaN."""
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if a.dtype != np.float32 and a.dtype != np.float64:
            a = a.astype(float)
        clipped = np.empty(a.shape)  # a new array: the step keeps it as the previous action
        if not unit_clip(a, clipped):
            raise ValueError(f"action contains NaN: {a.tolist()}")
        return clipped

    def _measure(self, beta: np.ndarray) -> tuple[float, float, bool]:
        """Distance ||beta - goal||_2 (rad), worst joint error (rad), and whether at a limit
        (compiled: numpy's reductions cost microseconds each, on every period)."""
        return goal_error(beta, self._goal, self.task.limit, self.task.limit)[:3]

    def _info(
        self,
        beta: np.ndarray,
        distance: float,
        worst: float,
        at_limit: bool,
        rewards: dict[str, float],
        diverged: bool = False,
    ) -> dict[str, Any]:
        """The step's ``info``: the reward terms ``rewards`` (name -> value) and the state."""
        reached = self._held >= self.task.hold_steps
        return {
            **rewards,
            "tracking_error": distance,
            "max_joint_error": worst,
            "goal_reached": reached,
            "joint_limit": at_limit,
            "is_success": reached,
            "diverged": diverged,
            "payload": self.arm.payload,
            "time": float(self.arm.data.time),
            "true_joint_angles": beta,
        }

    def _set_free_camera(self, cam: mujoco.MjvCamera) -> None:
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.camera_config["lookat"]
        cam.distance = self.camera_config["distance"]
        cam.azimuth = self.camera_config["azimuth"]
        cam.elevation = self.camera_config["elevation"]

    def _render_rgb(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.arm.model, self.height, self.width)
        camera: Any = self.camera if self.camera is not None else self._free_camera
        self._renderer.update_scene(self.arm.data, camera=camera)
        return self._renderer.render()

    def _render_human(self) -> None:
        if self._viewer is None:
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(
                self.arm.model, self.arm.data, show_left_ui=False, show_right_ui=False
            )
            with self._viewer.lock():
                self._set_free_camera(self._viewer.cam)
        if not self._viewer.is_running():
            return
        self._viewer.sync()
        # keep the window at real time: one control period per frame
        wait = self.dt - (time.perf_counter() - self._last_frame_time)
        if wait > 0:
            time.sleep(wait)
        self._last_frame_time = time.perf_counter()


def available_render_modes() -> list[str]:
    """The render modes this machine offers: ``rgb_array`` always (offscreen, given
    ``MUJOCO_GL``), ``human`` only with a display. An instance lists these in its
    ``metadata["render_modes"]``, so Gymnasium's ``check_env`` with its defaults tries only
    what can work here."""
    return [m for m in RENDER_MODES if m != "human" or _has_display()]


def _has_display() -> bool:
    """Whether a window can be opened (always assumed on macOS and Windows)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
