"""The Gymnasium environments ``FCRA-v0``, ``FCRA-v1`` and ``FCRA-v2``: joint-space goal
reaching on the MuJoCo twin (v1 and v2 are designed for reinforcement learning)."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from fcra_sim.arm import ArmError, Observation
from fcra_sim.config import ArmConfig
from fcra_sim.twin.kernels import (
    goal_error,
    joint_goal_observation,
    joint_loop_command,
    motor_goal_observation,
)
from fcra_sim.twin.model import motor_joint_map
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
    r"""Drive the flexible cable-driven arm's joints to a goal with motor velocities.

    ## Description
    The twin (:class:`fcra_sim.SimArm`) is an n-segment arm (default n = 3) of universal
    joints, each bent by three tension-only, pretensioned, elastic cables with friction,
    pulled by 3n leadscrew motors at the base. Cables of distal joints run through the guide
    holes of the proximal ones, so every motor moves several joints (coupling), and the
    payload at the tip (0 to 2.5 kg) changes the dynamics. An episode asks for one goal
    vector of the 2n joint angles; the agent commands the motor velocities at 50 Hz.

    ## Action Space
    ``Box(-1, 1, (3n,), float32)``: normalized motor velocities. Action ``a`` commands
    ``a * u_max`` rad/s (``u_max = cfg.motor_max_velocity``, 200 rad/s by default, about
    0.064 m/s of slider travel), held for one control period. Values outside [-1, 1] are
    clipped.

    | Num        | Action                                         | Min | Max | Unit  |
    |------------|------------------------------------------------|-----|-----|-------|
    | 3k .. 3k+2 | velocity of theta_3k+1 .. theta_3k+3 (joint k) | -1  | 1   | rad/s |

    (k = 0 .. n-1 counts joints from the base; entry i is motor theta_i+1.)

    ## Observation Space
    ``Box((7n,), float64)``, in this order (n = 3: 6 + 9 + 6 = 21 elements):

    | Num        | Observation                               | Min          | Max         | Unit |
    |------------|-------------------------------------------|--------------|-------------|------|
    | 0 .. 2n-1  | measured joint angles beta_1 .. beta_2n   | -pi          | pi          | rad  |
    | 2n .. 5n-1 | measured motor angles theta_1 .. theta_3n | -3 s_max g   | 3 s_max g   | rad  |
    | 5n .. 7n-1 | goal joint angles beta*_1 .. beta*_2n     | -range       | range       | rad  |

    ``range`` is ``cfg.joint_range`` (50 deg); motor angles are zero on the settled home pose
    and bounded by the slider travel ``s_max = cfg.slider_range`` times the screw gear
    ``g = 2 pi / lead`` (a slider moves at most 2 s_max from home). Joints stay within a few
    degrees of ``range`` unless the twin buckles (all cables pulled hard), which can overrun
    the limits; the observation is clipped to the bounds. Joint and motor angles
    carry the twin's encoder noise and quantization; joint velocities are not observed
    (stack frames if a policy needs them). Entries 2k and 2k+1 (0-based) are the two hinges
    of joint k, about z and then about y.

    ## Rewards
    ``reward = reward_tracking + reward_action + reward_limit`` with

    - ``reward_tracking = -tracking_weight * ||beta - beta*||_2``, the Euclidean joint error
      in rad of the true (noise-free) joint angles after the step;
    - ``reward_action = -action_weight * mean(a^2)`` on the clipped normalized action;
    - ``reward_limit = -limit_penalty`` on the step a joint reaches its limit (else 0). The
      default (500) is more than the tracking cost of a whole 500-step episode spent at a
      typical goal distance (about 0.5 rad), so crashing into a limit never pays.

    ``info`` holds the terms and ``tracking_error`` (rad), ``max_joint_error`` (rad),
    ``goal_reached``, ``joint_limit``, ``is_success``, ``diverged``, ``payload`` (kg),
    ``time`` (s) and ``true_joint_angles`` ([2n] rad). The twin itself is
    ``env.unwrapped.arm`` (a :class:`~fcra_sim.SimArm`: model, data, end effector, cable
    tensions); the episode's goal is ``env.unwrapped.goal``.

    ## Starting State
    The straight home pose with the motors at zero velocity, settled under gravity with the
    episode's payload (the arm sags slightly; time restarts at 0). The goal is drawn
    uniformly from ``[-goal_range, goal_range]^{2n}`` (default 20 deg per joint) unless
    ``options["goal"]`` gives it. The payload is ``payload`` kg, or drawn uniformly from
    ``payload_range`` when that is given, unless ``options["payload"]`` gives it. Sensor
    noise is seeded from the environment's generator, so ``reset(seed=s)`` reproduces an
    episode exactly.

    ## Episode End
    ### Termination
    - goal reached and held: every true joint angle within ``goal_tolerance`` (1 deg) of its
      goal for ``hold_steps`` (25, 0.5 s) consecutive steps;
    - a joint at its limit: some ``|beta_i| >= joint_range - limit_margin`` (49 deg by
      default), when ``terminate_on_limit`` (default True);
    - the simulation diverged (:class:`~fcra_sim.SimArm` raised ``ArmError``, e.g. every
      cable pulled hard into the slider end stops): reward ``-limit_penalty`` plus the
      tracking term, ``info["diverged"]`` True, the observation repeats the last valid one,
      and a warning is logged; ``step`` does not raise. ``reset()`` to go on.

    ### Truncation
    By the ``TimeLimit`` wrapper of ``gymnasium.make``: 500 steps (10 s) for ``FCRA-v0``.

    ## Arguments
    ```python
    import gymnasium, fcra_sim
    env = gymnasium.make("FCRA-v0", payload=0.5, goal_range=0.2)
    ```

    | Parameter            | Default       | Description                                        |
    |----------------------|---------------|----------------------------------------------------|
    | `cfg`                | `ArmConfig()` | the arm (segments, cables, sensors, timing)        |
    | `arm_config`         | None          | TOML arm file instead of `cfg` (`fcra calibrate`)  |
    | `payload`            | 0.0           | payload when `payload_range` is None, kg           |
    | `payload_range`      | None          | (low, high): payload drawn per reset, kg           |
    | `goal_range`         | 20 deg        | goal drawn from [-goal_range, goal_range]^2n, rad  |
    | `goal_tolerance`     | 1 deg         | goal reached: every joint this close, rad          |
    | `hold_steps`         | 25            | steps the goal must be held to terminate           |
    | `tracking_weight`    | 1.0           | weight of the tracking term, 1/rad                 |
    | `action_weight`      | 0.01          | weight of the action term                          |
    | `limit_penalty`      | 500.0         | penalty on reaching a joint limit                  |
    | `limit_margin`       | 1 deg         | "at the limit": this close to it, rad              |
    | `terminate_on_limit` | True          | end the episode at a joint limit                   |
    | `render_mode`        | None          | "rgb_array" (headless) or "human" (real-time window) |
    | `width`, `height`    | 480, 480      | rgb_array image size, px (at most 1280 x 960)      |
    | `camera`             | None          | a camera of the model ("side"); None: free camera  |
    | `camera_config`      | None          | free camera; None: `DEFAULT_CAMERA_CONFIG`         |

    Headless ``rgb_array`` rendering needs an offscreen OpenGL backend chosen before
    ``mujoco`` is first imported: ``MUJOCO_GL=egl`` (GPU or Mesa EGL) or ``MUJOCO_GL=osmesa``.
    ``human`` opens a passive MuJoCo viewer, paced at real time, and needs a display; an
    instance lists it in ``metadata["render_modes"]`` only where there is one, so
    ``gymnasium.utils.env_checker.check_env`` passes headless with its defaults.

    ## Version History
    * v0: first version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": RENDER_MODES, "render_fps": 50}
    REWARD_TERMS: ClassVar[tuple[str, ...]] = ("reward_tracking", "reward_action", "reward_limit")
    """Names of the reward terms in ``info``; the reward is their sum."""

    def __init__(
        self,
        cfg: ArmConfig | None = None,
        payload: float = 0.0,
        payload_range: tuple[float, float] | None = None,
        goal_range: float = float(np.deg2rad(20.0)),
        goal_tolerance: float = float(np.deg2rad(1.0)),
        hold_steps: int = 25,
        tracking_weight: float = 1.0,
        action_weight: float = 0.01,
        limit_penalty: float = 500.0,
        limit_margin: float = float(np.deg2rad(1.0)),
        terminate_on_limit: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera: str | None = None,
        camera_config: dict[str, Any] | None = None,
        arm_config: str | Path | None = None,
    ):
        if cfg is not None and arm_config is not None:
            raise ValueError("give cfg or arm_config (a TOML arm file), not both")
        self.cfg = cfg or (ArmConfig.from_toml(arm_config) if arm_config else ArmConfig())
        if not 0 < goal_range <= self.cfg.joint_range - limit_margin:
            raise ValueError(
                f"goal_range must be in (0, joint_range - limit_margin = "
                f"{self.cfg.joint_range - limit_margin:.4f}] rad, got {goal_range}"
            )
        if payload_range is not None and not (
            0 <= payload_range[0] <= payload_range[1] <= self.cfg.payload_max
        ):
            raise ValueError(
                f"payload_range must satisfy 0 <= low <= high <= {self.cfg.payload_max} kg, "
                f"got {payload_range}"
            )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}")
        if render_mode == "human" and not _has_display():
            raise gymnasium.error.Error(
                "render_mode='human' opens a MuJoCo viewer window and needs a display "
                "(DISPLAY/WAYLAND_DISPLAY is unset); use render_mode='rgb_array' headless"
            )
        self.payload = float(payload)
        self.payload_range = payload_range
        self.goal_range = float(goal_range)
        self.goal_tolerance = float(goal_tolerance)
        self.hold_steps = int(hold_steps)
        self.tracking_weight = float(tracking_weight)
        self.action_weight = float(action_weight)
        self.limit_penalty = float(limit_penalty)
        self.limit_margin = float(limit_margin)
        self._limit = self.cfg.joint_range - self.limit_margin  # "at the limit" from here, rad
        self.terminate_on_limit = bool(terminate_on_limit)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.camera_config = dict(camera_config or DEFAULT_CAMERA_CONFIG)

        self.arm = SimArm(self.cfg, payload=self.payload)
        self.arm.connect()
        self.dt = self.arm.dt
        self.metadata = {
            **self.metadata,
            "render_modes": available_render_modes(),
            "render_fps": round(1.0 / self.dt),
        }
        nj, nm = self.arm.n_joints, self.arm.n_motors
        self.action_space = spaces.Box(-1.0, 1.0, (nm,), np.float32)
        joint_bound = np.pi
        motor_bound = 3.0 * self.cfg.slider_range * self.cfg.screw_gear
        high = np.concatenate(
            [np.full(nj, joint_bound), np.full(nm, motor_bound), np.full(nj, self.cfg.joint_range)]
        )
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)

        self._goal = np.zeros(nj)
        self._held = 0
        self._last: tuple[np.ndarray, np.ndarray] = (np.zeros(high.shape), np.zeros(nj))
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
        payload = options.get("payload")
        if payload is None:
            payload = (
                self.payload
                if self.payload_range is None
                else float(self.np_random.uniform(*self.payload_range))
            )
        goal = options.get("goal")
        if goal is None:
            goal = self.np_random.uniform(-self.goal_range, self.goal_range, self.arm.n_joints)
        self._goal = self._checked_goal(goal)
        noise_seed = int(self.np_random.integers(2**32))
        obs = self._observation(self.arm.reset(payload=float(payload), seed=noise_seed))
        self._held = 0
        if self.render_mode == "human":
            self.render()
        beta = self.arm.true_joint_angles()
        self._last = (obs, beta)
        info = self._info(beta.copy(), *self._measure(beta), dict.fromkeys(self.REWARD_TERMS, 0.0))
        return obs.copy(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Command ``action * u_max`` for one control period (20 ms)."""
        a = self._clipped_action(action)
        try:
            self.arm.send_action(a * self.arm.u_max)
        except ArmError as err:
            if not self.arm.connected:
                raise
            return self._diverged(err)
        obs = self._observation(self.arm.get_observation())
        beta = self.arm.true_joint_angles()
        self._last = (obs, beta)
        distance, worst, at_limit = self._measure(beta)
        r_track = -self.tracking_weight * distance
        r_action = -self.action_weight * float(a @ a) / a.size
        r_limit = -self.limit_penalty if at_limit else 0.0
        self._held = self._held + 1 if worst < self.goal_tolerance else 0
        terminated = self._held >= self.hold_steps or (at_limit and self.terminate_on_limit)
        if self.render_mode == "human":
            self.render()
        rewards = {"reward_tracking": r_track, "reward_action": r_action, "reward_limit": r_limit}
        info = self._info(beta, distance, worst, at_limit, rewards)
        return obs.copy(), r_track + r_action + r_limit, terminated, False, info

    def _diverged(self, err: ArmError) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """End the episode on a diverged simulation: last valid observation, limit penalty."""
        gymnasium.logger.warn(f"FCRA-v0: {err}; episode terminated")
        obs, beta = self._last
        distance, worst, at_limit = self._measure(beta)
        rewards = {
            "reward_tracking": -self.tracking_weight * distance,
            "reward_action": 0.0,
            "reward_limit": -self.limit_penalty,
        }
        info = self._info(beta.copy(), distance, worst, at_limit, rewards, diverged=True)
        return obs.copy(), sum(rewards.values()), True, False, info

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
        if np.any(np.abs(goal) >= self._limit):
            raise ValueError(f"goal must lie within +-{self._limit:.4f} rad of home, got {goal}")
        return goal.copy()

    def _observation(self, obs: Any) -> np.ndarray:
        space = self.observation_space
        vector = np.empty(space.shape)
        motor_goal_observation(
            obs.joint_angles, obs.motor_angles, self._goal, space.low, space.high, vector
        )
        return vector

    def _clipped_action(self, action: Any) -> np.ndarray:
        """``action`` as floats clipped to [-1, 1]; ValueError on a wrong shape."""
        a = np.minimum(np.maximum(np.asarray(action, dtype=float), -1.0), 1.0)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        return a

    def _measure(self, beta: np.ndarray) -> tuple[float, float, bool]:
        """Distance ||beta - goal||_2 (rad), worst joint error (rad), and whether at a limit
        (compiled: numpy's reductions cost microseconds each, on every period)."""
        return goal_error(beta, self._goal, self._limit, self._limit)[:3]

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
        reached = self._held >= self.hold_steps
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


class FCRAEnvV1(FCRAEnv):
    r"""Drive the flexible cable-driven arm to a joint goal by setting joint targets.

    ## Description
    The task and the twin are those of ``FCRA-v0`` (:class:`FCRAEnv`: an n-segment arm of
    universal joints, each bent by three pretensioned elastic cables pulled by leadscrew
    motors; the payload at the tip, 0 to 2.5 kg, changes the dynamics): reach and hold one
    goal vector of the 2n joint angles, at 50 Hz. ``FCRA-v1`` changes what the agent commands,
    sees and is paid, so that standard agents learn it (see *Version History*).

    ## Action Space
    ``Box(-1, 1, (2n,), float32)``: normalized joint targets. Action ``a`` sets the target
    ``beta_tgt = a * target_range`` (rad; ``target_range = joint_range - 1 deg`` = 49 deg)
    of a low-level joint loop that runs in the same 20 ms period: the joint velocity
    ``v = clip(loop_gain * (beta_tgt - beta), -joint_speed, joint_speed)`` (rad/s, from the
    measured joint angles ``beta``; ``loop_gain`` 4 /s, ``joint_speed`` 0.5 rad/s) turned into
    motor velocities ``u = M v`` by the geometric cable map ``M``
    (:func:`fcra_sim.twin.model.motor_joint_map`, [3n, 2n]), clipped to the motor limit by the twin
    and held for the period. Values outside [-1, 1] are clipped.

    | Num       | Action                                      | Min | Max | Unit |
    |-----------|---------------------------------------------|-----|-----|------|
    | 2k, 2k+1  | target of joint k about z, then about y      | -1  | 1   | 1    |

    Why: ``FCRA-v0``'s 3n motor velocities have an n-dimensional null space (pulling a
    joint's three cables together changes only its pretension, and done hard it buckles the
    arm), distal cables run through every proximal joint (one motor moves several joints),
    one full action moved a joint several degrees per step, and a motor that keeps turning
    after its joint stopped (at a limit, or against a stretched cable) winds up cable stretch
    that later takes many steps to unwind. Here ``M`` undoes the routing coupling and keeps
    every cable's tension on the straight pose, the targets stay inside the joint range so
    the loop never winds up against a limit, and a = 0 holds the home pose. The loop is
    gentle (time constant 0.25 s; 6 /s with 1 rad/s already oscillates at 2.5 kg, from the
    latency and the cable lag) and kinematic: it ignores cable stretch, friction and the
    payload's sag, so the constant target ``a = goal / target_range`` is 0.5-2.5 deg off
    after 1 s and 0.1-0.3 deg after 5 s (twin, 0 and 2.5 kg). What is left to learn is to
    find the goal's target from the observation, and to lead it so the arm gets there
    sooner and holds it under each payload.

    ## Observation Space
    ``Box((11n,), float64)``, in this order (n = 3: 6 + 6 + 6 + 6 + 9 = 33 elements):

    | Num         | Observation                                     | Min  | Max | Unit  |
    |-------------|-------------------------------------------------|------|-----|-------|
    | 0 .. 2n-1   | measured joint angles beta                      | -pi  | pi  | rad   |
    | 2n .. 4n-1  | joint velocity estimate (beta_t - beta_t-1)/dt  | -10  | 10  | rad/s |
    | 4n .. 6n-1  | goal error beta* - beta                         | -2pi | 2pi | rad   |
    | 6n .. 8n-1  | previous action a_t-1 (the one just applied)    | -1   | 1   | 1     |
    | 8n .. 11n-1 | slider positions theta / (s_max g)              | -3   | 3   | 1     |

    All from the twin's sensors (encoder noise and quantization): the velocity is the finite
    difference of two measured joint readings (0 on the first observation; encoder noise gives
    it about 0.01 rad/s rms), the error uses the measured joint angles. The slider positions
    are the motor angles ``theta`` over the slider travel ``s_max = cfg.slider_range`` times
    the screw gear ``g = 2 pi / lead``, so every element is of order one; they show the cable
    state (stretch and slack move the sliders away from ``M beta``). Entries 2k and 2k+1
    (0-based) of each joint block are the two hinges of joint k, about z and then about y.

    ## Rewards
    ``reward = reward_tracking + reward_smoothness + reward_limit + reward_diverged`` (every
    term is in ``info``), with

    - ``reward_tracking = -tracking_weight * ||beta - beta*||_2``, the Euclidean joint error in
      rad of the true (noise-free) joint angles after the step: a gradient everywhere, of the
      same size near and far from the goal, so the last degree pays as much as the first;
    - ``reward_smoothness = -smoothness_weight * mean((a - a_prev)^2)``, against chattering
      targets;
    - ``reward_limit = -limit_weight * sum_i (max(0, |beta_i| - (joint_range - limit_band))
      / limit_band)^2``: zero more than ``limit_band`` (10 deg) from a joint limit, then
      growing smoothly to ``limit_weight`` per joint at the limit, instead of ``FCRA-v0``'s
      -500 step;
    - ``reward_diverged = -diverged_penalty`` on the step the simulation diverged (else 0).

    Every term is <= 0; all are 0 at the goal with a steady target. There is no term on the
    size of the action: a target is not an effort, and such a term would pull the held pose
    off the goal. ``info`` also holds ``tracking_error`` (rad), ``max_joint_error`` (rad),
    ``goal_reached`` and ``is_success`` (every joint within ``goal_tolerance`` for the last
    ``hold_steps`` steps), ``joint_limit`` (some joint within 1 deg of its limit),
    ``diverged``, ``payload`` (kg), ``time`` (s) and ``true_joint_angles`` ([2n] rad).

    ## Starting State
    As ``FCRA-v0``: the straight home pose with the motors at rest, settled under gravity with
    the episode's payload; time restarts at 0. The goal is drawn uniformly from
    ``[-goal_range, goal_range]^{2n}`` (default 20 deg per joint) unless ``options["goal"]``
    gives it. The payload is ``payload`` kg, or drawn uniformly from ``payload_range`` when
    that is given, unless ``options["payload"]`` gives it. The previous action is zero.
    ``reset(seed=s)`` reproduces the episode exactly (goal, payload draw, sensor noise).

    ## Episode End
    ### Termination
    Only when the simulation diverged (:class:`~fcra_sim.SimArm` raised ``ArmError``; the
    loop cannot pull a joint's three cables together, so this takes a broken configuration):
    ``reward_diverged`` is paid, ``info["diverged"]`` is True, the observation repeats the
    last valid one and a warning is logged; ``step`` does not raise. The default penalty
    (1000) is more than 250 steps at a 4 rad joint error, so a diverged episode never pays.
    Reaching the goal does not end the episode (it has to be held), nor does nearing a joint
    limit (``reward_limit`` says so smoothly), so ending early is never a way out of the
    negative rewards.

    ### Truncation
    By the ``TimeLimit`` wrapper of ``gymnasium.make``: 250 steps (5 s) for ``FCRA-v1``.

    ## Arguments
    ```python
    import gymnasium, fcra_sim
    env = gymnasium.make("FCRA-v1", payload_range=(0.0, 2.5))
    ```

    | Parameter           | Default       | Description                                       |
    |---------------------|---------------|---------------------------------------------------|
    | `cfg`               | `ArmConfig()` | the arm (segments, cables, sensors, timing)       |
    | `arm_config`        | None          | TOML arm file instead of `cfg` (`fcra calibrate`) |
    | `payload`           | 0.0           | payload when `payload_range` is None, kg          |
    | `payload_range`     | None          | (low, high): payload drawn per reset, kg          |
    | `goal_range`        | 20 deg        | goal drawn from [-goal_range, goal_range]^2n, rad |
    | `goal_tolerance`    | 1 deg         | success: every joint this close, rad              |
    | `hold_steps`        | 25            | steps it must be held for `is_success`            |
    | `loop_gain`         | 4.0           | low-level loop gain, 1/s                          |
    | `joint_speed`       | 0.5           | the loop's joint velocity limit, rad/s            |
    | `tracking_weight`   | 1.0           | weight of the tracking term, 1/rad                |
    | `smoothness_weight` | 0.01          | weight of the target-change term                  |
    | `limit_weight`      | 1.0           | limit term per joint at its limit                 |
    | `limit_band`        | 10 deg        | the limit term starts this far from a limit, rad  |
    | `diverged_penalty`  | 1000.0        | penalty on a diverged simulation                  |
    | `render_mode`, `width`, `height`, `camera`, `camera_config` | | as ``FCRA-v0``   |

    ## Version History
    * v2: :class:`FCRAEnvV2`, the same with each target held for 5 periods (10 Hz
      decisions); the learning baseline is measured on it.
    * v1: joint targets of a low-level joint loop through the geometric cable map (2n
      actions instead of 3n motor velocities); observations with joint velocity estimates,
      the goal error, the previous action and normalized slider positions; smooth limit and
      target-change terms instead of the -500 limit penalty and the action term; no
      termination at the goal or at a joint limit; 250-step time limit.
    * v0: first version (:class:`FCRAEnv`).
    """

    REWARD_TERMS: ClassVar[tuple[str, ...]] = (
        "reward_tracking",
        "reward_smoothness",
        "reward_limit",
        "reward_diverged",
    )

    def __init__(
        self,
        cfg: ArmConfig | None = None,
        payload: float = 0.0,
        payload_range: tuple[float, float] | None = None,
        goal_range: float = float(np.deg2rad(20.0)),
        goal_tolerance: float = float(np.deg2rad(1.0)),
        hold_steps: int = 25,
        loop_gain: float = 4.0,
        joint_speed: float = 0.5,
        tracking_weight: float = 1.0,
        smoothness_weight: float = 0.01,
        limit_weight: float = 1.0,
        limit_band: float = float(np.deg2rad(10.0)),
        diverged_penalty: float = 1000.0,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera: str | None = None,
        camera_config: dict[str, Any] | None = None,
        arm_config: str | Path | None = None,
    ):
        super().__init__(
            cfg,
            arm_config=arm_config,
            payload=payload,
            payload_range=payload_range,
            goal_range=goal_range,
            goal_tolerance=goal_tolerance,
            hold_steps=hold_steps,
            tracking_weight=tracking_weight,
            limit_penalty=diverged_penalty,
            terminate_on_limit=False,
            render_mode=render_mode,
            width=width,
            height=height,
            camera=camera,
            camera_config=camera_config,
        )
        for name, value in [("loop_gain", loop_gain), ("joint_speed", joint_speed)]:
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 0 < limit_band < self.cfg.joint_range:
            raise ValueError(
                f"limit_band must be in (0, joint_range = {self.cfg.joint_range:.4f}) rad, "
                f"got {limit_band}"
            )
        self.loop_gain = float(loop_gain)
        self.joint_speed = float(joint_speed)
        self.smoothness_weight = float(smoothness_weight)
        self.limit_weight = float(limit_weight)
        self.limit_band = float(limit_band)
        self.diverged_penalty = float(diverged_penalty)
        self.target_range = self._limit
        self._band_start = self.cfg.joint_range - self.limit_band  # the limit term from here
        nj, nm = self.arm.n_joints, self.arm.n_motors
        self._joint_to_motor = np.ascontiguousarray(motor_joint_map(self.cfg))  # [3n, 2n]
        self._command = np.empty(nm)  # the loop's motor velocities of a period, rad/s
        self._slider_scale = 1.0 / (self.cfg.slider_range * self.cfg.screw_gear)
        self.action_space = spaces.Box(-1.0, 1.0, (nj,), np.float32)
        high = np.concatenate(
            [
                np.full(nj, np.pi),
                np.full(nj, 10.0),
                np.full(nj, 2 * np.pi),
                np.ones(nj),
                np.full(nm, 3.0),
            ]
        )
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self._prev_action = np.zeros(nj)
        self._prev_joints: np.ndarray | None = None
        self._last = (np.zeros(high.shape), np.zeros(nj))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Home pose, settled, with a new goal and payload; options as ``FCRA-v0``."""
        self._prev_action = np.zeros(self.arm.n_joints)
        self._prev_joints = None
        return super().reset(seed=seed, options=options)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Set the joint targets ``action * target_range`` for one control period (20 ms)."""
        return self._hold(action, 1)

    def _hold(
        self, action: np.ndarray, periods: int
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the joint targets ``action * target_range`` for up to ``periods`` control
        periods (fewer if the simulation diverges). ``reward_tracking`` and ``reward_limit``
        are the means of their per-period values over the periods run, ``reward_smoothness``
        counts the target's change once (unless the first period diverges), and the
        observation and ``info`` are those after the last period. Only the last period's
        observation is built (the intermediate ones would be discarded)."""
        a = self._clipped_action(action)
        change = a - self._prev_action
        self._prev_action = a
        target = a * self.target_range
        command = self._command
        tracking = limit = 0.0
        run = 0
        diverged = False
        reading = previous = None
        for _ in range(periods):
            joint_loop_command(
                target,
                self._prev_joints,
                self.loop_gain,
                self.joint_speed,
                self._joint_to_motor,
                command,
            )
            try:
                self.arm.send_action(command)
            except ArmError as err:
                if not self.arm.connected:
                    raise
                gymnasium.logger.warn(f"FCRA-v1: {err}; episode terminated")
                diverged = True
                break
            reading = self.arm.get_observation()
            previous, self._prev_joints = self._prev_joints, reading.joint_angles
            beta = self.arm.true_joint_angles()
            distance, worst, at_limit, over = goal_error(
                beta, self._goal, self._limit, self._band_start
            )
            tracking += distance
            limit += (over / self.limit_band) ** 2
            self._held = self._held + 1 if worst < self.goal_tolerance else 0
            run += 1
            if self.render_mode == "human":
                self.render()
        ran = reading is not None  # a period ran, so the target's change acted
        if ran:
            self._last = (self._vector(reading, previous), beta)
        else:  # the first period diverged: the state the step started from
            distance, worst, at_limit = self._measure(self._last[1])
        obs, beta = self._last
        if diverged:  # the period that diverged counts with the last valid state's error
            tracking += distance
            run += 1
        change_sq = math.hypot(*change.tolist()) ** 2 if ran else 0.0
        rewards = {
            "reward_tracking": -self.tracking_weight * tracking / run,
            "reward_smoothness": -self.smoothness_weight * change_sq / a.size,
            "reward_limit": -self.limit_weight * limit / run,
            "reward_diverged": -self.diverged_penalty if diverged else 0.0,
        }
        info = self._info(
            beta.copy() if diverged else beta, distance, worst, at_limit, rewards, diverged
        )
        return obs.copy(), sum(rewards.values()), diverged, False, info

    def _observation(self, obs: Observation) -> np.ndarray:
        """The v1 vector of one reading; keeps the reading for the velocity estimate and the
        low-level loop."""
        previous = obs.joint_angles if self._prev_joints is None else self._prev_joints
        self._prev_joints = obs.joint_angles
        return self._vector(obs, previous)

    def _vector(self, obs: Observation, previous: np.ndarray) -> np.ndarray:
        """The v1 vector of the reading ``obs``, whose period started at the joint angles
        ``previous`` (rad)."""
        space = self.observation_space
        vector = np.empty(space.shape)
        joint_goal_observation(
            obs.joint_angles,
            previous,
            self._goal,
            self._prev_action,
            obs.motor_angles,
            self.dt,
            self._slider_scale,
            space.low,
            space.high,
            vector,
        )
        return vector


class FCRAEnvV2(FCRAEnvV1):
    r"""``FCRA-v1`` with each joint target held for ``action_repeat`` control periods.

    ## Description
    The task, the twin, the low-level joint loop, the action and the observation are those of
    ``FCRA-v1`` (:class:`FCRAEnvV1`, whose manual this one amends): reach and hold one goal
    vector of the 2n joint angles within 5 s. ``FCRA-v2`` lets the agent decide every
    ``action_repeat`` (default 5) periods of 20 ms, at 10 Hz instead of 50 Hz; the loop and
    the twin still run at 50 Hz in between.

    Why: at 50 Hz one target moves a joint by at most ``joint_speed * dt`` = 0.01 rad before
    the next one replaces it, against tracking costs of order 0.3 rad per step, so the
    return depends on one action by about 1 % and a critic (TD3, SAC) has to learn that small
    slope of Q in a out of its noise; with the loop's 0.25 s time constant, 50 Hz is also far
    faster than anything the task asks for. Holding a target for 100 ms makes each action's
    effect five times larger and the horizon five times shorter (50 decisions per episode,
    gamma 0.95 looks about 2 s ahead), while the same physics, sensors and 5 s episodes are
    kept: the zero-action policy (the arm stays home) does exactly what it does in
    ``FCRA-v1``, and the constant target ``a = goal / target_range`` still ends 0.1-0.3 deg
    off.

    ## Action Space
    As ``FCRA-v1``: ``Box(-1, 1, (2n,), float32)``, joint targets ``a * target_range`` (rad),
    here held for ``action_repeat`` periods.

    ## Observation Space
    As ``FCRA-v1`` (``Box((11n,), float64)``), read after the last of the step's periods: the
    joint velocity estimate is the finite difference over that last period, the previous
    action is the target just held.

    ## Rewards
    The ``FCRA-v1`` terms, each accumulated over the step's periods:
    ``reward = reward_tracking + reward_smoothness + reward_limit + reward_diverged`` with
    ``reward_tracking`` and ``reward_limit`` the means of their ``FCRA-v1`` values over the
    periods run (so a step's reward is on the ``FCRA-v1`` scale, about -0.35 at a 20 deg
    error), ``reward_smoothness = -smoothness_weight * mean((a - a_prev)^2)`` once per step
    (the target changes once), and ``reward_diverged`` the penalty if the simulation diverged
    in one of the periods. ``info`` holds the four terms of the step and the rest of
    ``FCRA-v1``'s ``info`` after its last period; ``goal_reached`` still counts ``hold_steps``
    periods (0.5 s by default).

    ## Starting State
    As ``FCRA-v1``.

    ## Episode End
    Termination as ``FCRA-v1`` (only a diverged simulation; the step stops at that period).
    Truncation by the ``TimeLimit`` wrapper of ``gymnasium.make``: 50 steps (250 periods,
    5 s) for ``FCRA-v2``.

    ## Arguments
    Those of ``FCRA-v1``, and

    | Parameter       | Default | Description                                  |
    |-----------------|---------|----------------------------------------------|
    | `action_repeat` | 5       | control periods (20 ms each) per step        |

    ## Version History
    * v2: each target held for 5 periods (10 Hz decisions), the reward terms accumulated
      over them, a 50-step time limit. The learning baseline (TD3) is
      ``benchmarks/bench_rl.py``.
    * v1, v0: :class:`FCRAEnvV1`, :class:`FCRAEnv`.
    """

    def __init__(self, *args: Any, action_repeat: int = 5, **kwargs: Any):
        super().__init__(*args, **kwargs)
        if not action_repeat >= 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        self.action_repeat = int(action_repeat)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / (self.dt * action_repeat))}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the joint targets ``action * target_range`` for ``action_repeat`` periods."""
        return self._hold(action, self.action_repeat)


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
