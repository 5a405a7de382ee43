"""FCRA-v0, FCRA-v1 and FCRA-v2: Gymnasium's checker, make/make_vec, payload, seeding,
rendering, SB3."""

from __future__ import annotations

import functools

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker
from hypothesis import given, settings
from hypothesis import strategies as st

import fcra_sim  # noqa: F401  (registers FCRA-v0, FCRA-v1 and FCRA-v2)
from fcra_sim import ArmConfig
from fcra_sim.twin.env import FCRAEnv
from fcra_sim.twin.env_parts import (
    VERSIONS,
    EnvVersion,
    MotorGoalObservation,
    MotorVelocities,
    ShapedReward,
    Task,
)
from fcra_sim.twin.model import motor_joint_map


@functools.cache
def gl_available() -> bool:
    """Whether this process can render offscreen (MUJOCO_GL chosen in conftest.py)."""
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception:
        return False
    return True


needs_gl = pytest.mark.skipif("not gl_available()", reason="no OpenGL (tried EGL and OSMesa)")


def rollout(env: gymnasium.Env, actions: np.ndarray, **reset_kwargs) -> tuple[np.ndarray, ...]:
    """[T+1, obs] observations and [T] rewards of a fixed action sequence."""
    obs, _ = env.reset(**reset_kwargs)
    observations, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        observations.append(obs)
        rewards.append(reward)
        assert not (terminated or truncated)
    return np.array(observations), np.array(rewards)


@pytest.fixture(scope="module")
def env():
    env = FCRAEnv()
    yield env
    env.close()


def test_gymnasium_checker_passes():
    env = gymnasium.make("FCRA-v0", payload=0.5)
    # The render check would also make a "human" env, which needs a display; rgb_array is
    # checked in test_render_rgb_array.
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_make_spaces_and_units():
    env = gymnasium.make("FCRA-v0", payload=0.5)
    assert env.spec.max_episode_steps == 500
    assert env.metadata["render_fps"] == 50 == round(1 / env.unwrapped.dt)
    assert env.action_space.shape == (9,)
    assert env.observation_space.shape == (21,)
    obs, info = env.reset(seed=3)
    assert info["payload"] == 0.5
    base = env.unwrapped
    np.testing.assert_array_equal(obs[15:], base.goal)  # goal is the last 2n entries
    assert np.all(np.abs(base.goal) <= np.deg2rad(20))
    np.testing.assert_allclose(obs[:6], base.arm.true_joint_angles(), atol=np.deg2rad(0.1))
    np.testing.assert_allclose(obs[6:15], 0.0, atol=0.01)  # motor encoders zeroed at home
    # a=+1 on motor 0 for one step: 200 rad/s for 20 ms minus latency and drive lag
    obs, *_ = env.step(np.eye(9, dtype=np.float32)[0])
    assert 1.0 < obs[6] <= 200 * 0.02
    env.close()


def test_reward_terms_and_goal_termination(env):
    """At the goal with zero action the reward is ~0 and the episode ends after hold_steps."""
    env.reset(seed=0)
    goal = env.arm.true_joint_angles()  # the settled home pose itself
    env.reset(seed=0, options={"goal": goal})
    zero = np.zeros(9, dtype=np.float32)
    for k in range(1, env.task.hold_steps + 1):
        _, reward, terminated, truncated, info = env.step(zero)
        assert reward == pytest.approx(-info["tracking_error"])
        assert info["tracking_error"] < np.deg2rad(0.1)
        assert terminated == (k == env.task.hold_steps)
    assert info["is_success"] and not truncated
    # the action term: -action_weight * mean(a^2)
    env.reset(seed=0)
    *_, info = env.step(np.full(9, 0.5, dtype=np.float32))
    assert info["reward_action"] == pytest.approx(-0.01 * 0.25)


@pytest.mark.parametrize("payload", [0.0, 2.5])
def test_task_is_solvable(payload):
    """A gentle joint-space P controller through the geometric motor-joint map reaches and
    holds sampled goals well inside the time limit, with and without the heaviest payload."""
    env = gymnasium.make("FCRA-v0")
    gain = 2.0  # rad/s of joint motion per rad of joint error
    to_motors = motor_joint_map(env.unwrapped.cfg) / env.unwrapped.arm.u_max[:, None]
    for seed in range(3):
        obs, _ = env.reset(seed=seed, options={"payload": payload})
        for _ in range(500):
            action = np.clip(to_motors @ (gain * (obs[15:] - obs[:6])), -1, 1)
            obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
            if terminated or truncated:
                break
        assert info["is_success"] and not info["joint_limit"], seed
        assert info["time"] < 4.0  # s, 200 of the 500 steps
        assert info["max_joint_error"] < np.deg2rad(1.0)
    env.close()


def test_time_limit_truncates():
    env = gymnasium.make("FCRA-v0")
    env.reset(seed=0, options={"goal": np.full(6, 0.3)})
    zero = np.zeros(9, dtype=np.float32)
    for k in range(1, 501):
        _, _, terminated, truncated, info = env.step(zero)
        assert not terminated
        assert truncated == (k == 500)
    assert info["time"] == pytest.approx(500 * 0.02)
    env.close()


def test_joint_limit_terminates_with_penalty(env):
    """Releasing joint 1's first cable and pulling the other two bends beta_1 into its limit."""
    env.reset(seed=0, options={"goal": np.zeros(6)})
    pull = np.zeros(9, dtype=np.float32)
    pull[0], pull[1:3] = -1.0, 1.0
    for _ in range(100):
        _, reward, terminated, _, info = env.step(pull)
        if terminated:
            break
    assert terminated and info["joint_limit"] and not info["goal_reached"]
    assert info["reward_limit"] == -500.0
    assert reward == pytest.approx(-500.0 + info["reward_tracking"] + info["reward_action"])
    beta = info["true_joint_angles"]
    assert beta[0] <= -np.deg2rad(49.0)


def test_diverged_simulation_ends_the_episode_without_raising():
    """A twin integrated with a far too long timestep diverges; step() ends the episode. (A
    config with that step is refused, so the step is lengthened on the built model.)"""
    env = FCRAEnv(terminate_on_limit=False)
    env.reset(seed=0)
    env.arm.model.opt.timestep = 0.02
    pull = np.ones(9, dtype=np.float32)
    with pytest.warns(UserWarning, match="diverged"):
        for _ in range(200):
            obs, reward, terminated, _, info = env.step(pull)
            if info["diverged"]:
                break
    assert terminated and info["diverged"]
    assert reward == pytest.approx(-500.0 + info["reward_tracking"])
    assert env.observation_space.contains(obs)
    env.arm.model.opt.timestep = ArmConfig().timestep
    obs, info = env.reset(seed=0)  # and the twin runs again after a reset
    _, _, terminated, _, info = env.step(np.zeros(9, dtype=np.float32))
    assert not terminated and not info["diverged"]
    env.close()


def test_payload_option_changes_the_dynamics(env):
    actions = np.tile(np.array([0.3, -0.15, -0.15, 0, 0, 0, 0.2, -0.1, -0.1], np.float32), (50, 1))
    goal = np.zeros(6)
    light, _ = rollout(env, actions, seed=1, options={"payload": 0.0, "goal": goal})
    heavy, _ = rollout(env, actions, seed=1, options={"payload": 2.5, "goal": goal})
    assert env.arm.payload == 2.5
    rms = np.sqrt(np.mean((light[:, :6] - heavy[:, :6]) ** 2))
    assert rms > np.deg2rad(0.5), np.rad2deg(rms)
    # the next reset without options goes back to the constructor's payload
    _, info = env.reset()
    assert info["payload"] == 0.0


def test_seeding_is_reproducible():
    a, b = FCRAEnv(), FCRAEnv()
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (30, 9)).astype(np.float32)
    obs_a, rew_a = rollout(a, actions, seed=7)
    obs_b, rew_b = rollout(b, actions, seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)  # goal, sensor noise and physics
    np.testing.assert_array_equal(rew_a, rew_b)
    obs_c, _ = rollout(a, actions, seed=8)
    assert not np.array_equal(obs_a[0, 15:], obs_c[0, 15:])  # another goal
    # sensor noise is seeded too: same goal and physics, different noise
    goal = a.goal
    n1, _ = rollout(a, actions[:3], seed=1, options={"goal": goal})
    n2, _ = rollout(a, actions[:3], seed=2, options={"goal": goal})
    assert 0 < np.max(np.abs(n1[:, :6] - n2[:, :6])) < np.deg2rad(0.1)
    a.close()
    b.close()


def test_payload_range_and_bad_options():
    env = FCRAEnv(cfg=ArmConfig(n_segments=2), payload_range=(1.0, 2.0))
    assert env.observation_space.shape == (4 + 6 + 4,)
    payloads = {env.reset(seed=s)[1]["payload"] for s in range(5)}
    assert len(payloads) == 5 and all(1.0 <= p <= 2.0 for p in payloads)
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": np.zeros(3)})
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": np.full(4, np.deg2rad(60))})
    with pytest.raises(ValueError, match="payload"):
        env.reset(options={"payload": 3.0})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5, np.float32))
    env.close()
    with pytest.raises(ValueError, match="goal_range"):
        FCRAEnv(goal_range=1.0)


@pytest.mark.parametrize("version", ["FCRA-v0", "FCRA-v1", "FCRA-v2"])
def test_actions_are_clipped_to_the_box_and_nan_is_refused(version):
    """Out-of-box entries (infinities too) act as the box's edge, in any dtype; a NaN never
    reaches the motors: the step raises before a command is sent."""
    clipped, edge = FCRAEnv(version, payload=0.5), FCRAEnv(version, payload=0.5)
    n = clipped.action_space.shape[0]
    wild = np.array([np.inf, -np.inf, 7.0, -0.25] + [0.5] * (n - 4))
    for env in (clipped, edge):
        env.reset(seed=3)
    obs_wild = clipped.step(wild)[0]
    obs_edge = edge.step(np.clip(wild, -1.0, 1.0).astype(np.float32))[0]
    np.testing.assert_array_equal(obs_wild, obs_edge)
    np.testing.assert_array_equal(clipped.step(list(np.clip(wild, -1, 1)))[0], edge.step(
        np.clip(wild, -1.0, 1.0))[0])  # fmt: skip
    time = clipped.arm.data.time
    with pytest.raises(ValueError, match="action contains NaN"):
        clipped.step(np.where(np.arange(n) == 2, np.nan, 0.0))
    assert clipped.arm.data.time == time  # nothing ran
    clipped.close()
    edge.close()


def test_make_vec_sync():
    envs = gymnasium.make_vec("FCRA-v0", num_envs=2, vectorization_mode="sync")
    obs, _ = envs.reset(seed=[0, 1])
    assert obs.shape == (2, 21)
    assert not np.array_equal(obs[0, 15:], obs[1, 15:])
    for _ in range(3):
        obs, reward, terminated, _, _ = envs.step(envs.action_space.sample())
    assert obs.shape == (2, 21) and reward.shape == (2,) and terminated.dtype == bool
    envs.close()


@needs_gl
def test_render_rgb_array():
    env = FCRAEnv(render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    env_render_passive_checker(env)
    image = env.render()
    assert image.shape == (64, 96, 3) and image.dtype == np.uint8
    assert image.std() > 5  # the arm is in view, not a blank frame
    for _ in range(25):
        env.step(np.eye(9, dtype=np.float32)[0])
    assert np.mean(np.abs(env.render().astype(int) - image)) > 0.1  # the arm moved
    env.close()
    env.close()


def test_human_mode_needs_a_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(gymnasium.error.Error, match="display"):
        FCRAEnv(render_mode="human")


def test_stable_baselines3_ppo_updates_its_policy_on_the_env():
    """PPO runs on FCRA-v0: 256 steps (4 rollouts) change every policy weight, finitely, and
    its actions stay in the action space. Whether it learns the task takes minutes:
    benchmarks/bench_rl.py measures that."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    env = gymnasium.make("FCRA-v0", payload=1.0)
    model = PPO(
        "MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=2, seed=0, device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    before = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    after = model.policy.state_dict()
    assert "action_net.weight" in before and "value_net.weight" in before
    for name, value in before.items():
        assert bool(after[name].isfinite().all()), name
        assert not bool((after[name] == value).all()), f"{name} did not change"
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    env.close()


# -- FCRA-v1 --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def env_v1():
    env = FCRAEnv("FCRA-v1")
    yield env
    env.close()


def test_v1_checker_passes():
    env = gymnasium.make("FCRA-v1", payload_range=(0.0, 2.5))
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_v1_spaces_blocks_and_low_level_loop():
    env = gymnasium.make("FCRA-v1", payload=0.5)
    assert env.spec.max_episode_steps == 250
    assert env.action_space.shape == (6,) and env.observation_space.shape == (33,)
    base = env.unwrapped
    obs, _ = env.reset(seed=3)
    np.testing.assert_allclose(obs[:6], base.arm.true_joint_angles(), atol=np.deg2rad(0.1))
    np.testing.assert_array_equal(obs[6:12], 0.0)  # no velocity estimate on the first reading
    np.testing.assert_allclose(obs[12:18], base.goal - obs[:6])
    np.testing.assert_array_equal(obs[18:24], 0.0)  # no previous action
    np.testing.assert_allclose(obs[24:], 0.0, atol=0.01)  # sliders at home
    a = np.array([0.5, 0, 0, 0, 0, -0.01], np.float32)
    new, *_ = env.step(a)
    # the loop: 4 /s times the target error, at most 0.5 rad/s, through the cable map
    velocity = np.clip(4.0 * (a * np.deg2rad(49.0) - obs[:6]), -0.5, 0.5)
    assert abs(velocity[0]) == 0.5 and abs(velocity[5]) < 0.5
    np.testing.assert_allclose(base.arm.last_command, motor_joint_map(base.cfg) @ velocity)
    np.testing.assert_allclose(new[6:12], (new[:6] - obs[:6]) / 0.02)
    np.testing.assert_allclose(new[12:18], base.goal - new[:6])
    np.testing.assert_array_equal(new[18:24], a)
    gear = base.cfg.slider_range * base.cfg.screw_gear
    np.testing.assert_allclose(new[24:] * gear, base.arm.get_observation().motor_angles)
    for _ in range(149):  # 3 s on one target: joint 0 gets there, the others stay home
        new, *_ = env.step(a)
    target = a * np.deg2rad(49.0)
    assert abs(new[0] - target[0]) < np.deg2rad(1.0)
    assert np.all(np.abs(new[1:6] - target[1:]) < np.deg2rad(1.0)), np.rad2deg(new[:6])
    env.close()


def test_v1_reward_terms_add_up(env_v1):
    env = env_v1
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    previous = np.zeros(6)
    for _ in range(20):
        a = rng.uniform(-0.6, 0.6, 6).astype(np.float32)
        a[0] = 1.7  # outside the box: clipped
        _, reward, terminated, truncated, info = env.step(a)
        clipped = np.clip(a.astype(float), -1, 1)
        assert reward == pytest.approx(sum(info[k] for k in ShapedReward.TERMS))
        error = info["true_joint_angles"] - env.goal
        assert info["reward_tracking"] == pytest.approx(-np.linalg.norm(error))
        change = clipped - previous
        assert info["reward_smoothness"] == pytest.approx(-0.01 * np.mean(change**2))
        assert info["reward_limit"] == 0.0 and info["reward_diverged"] == 0.0
        assert not (terminated or truncated)
        previous = clipped


def test_v1_limit_term_grows_without_ending_the_episode(env_v1):
    """A target at the limit is paid for as the joint nears it; the episode goes on. (The
    joint stops short of 49 deg: the kinematic cable map is off that far from straight.)"""
    env = env_v1
    env.reset(seed=0, options={"goal": np.zeros(6)})
    push = np.eye(6, dtype=np.float32)[0]
    limits = []
    for _ in range(150):
        *_, terminated, _, info = env.step(push)
        assert not terminated
        limits.append(info["reward_limit"])
    beta = info["true_joint_angles"]
    start = env.cfg.joint_range - env.reward.limit_band
    assert start < beta[0] < env.cfg.joint_range
    over = np.maximum(np.abs(beta) - start, 0.0) / env.reward.limit_band
    assert info["reward_limit"] == pytest.approx(-np.sum(over**2))
    assert limits[0] == 0.0 and -1.0 < limits[-1] < 0.0


@pytest.mark.parametrize("payload", [0.0, 2.5])
def test_v1_task_is_solvable_by_a_linear_policy(payload):
    """The goal read from the observation as the target (a linear policy) holds every joint
    within 1 deg at the time limit, with and without the heaviest payload."""
    env = gymnasium.make("FCRA-v1")
    for seed in range(2):
        obs, _ = env.reset(seed=seed, options={"payload": payload})
        done = False
        while not done:
            target = obs[:6] + obs[12:18]  # joint angles + goal error
            action = np.clip(target / np.deg2rad(49.0), -1, 1).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        assert truncated and info["is_success"], seed
        assert info["max_joint_error"] < np.deg2rad(1.0)
    env.close()


def assert_seeded_rollouts_equal(version: str, steps: int, seed: int) -> None:
    """Two fresh ``version`` envs (payload drawn from 0-2.5 kg) give the same observations
    and rewards on the same random actions from ``reset(seed=seed)``."""
    a, b = (FCRAEnv(version, payload_range=(0.0, 2.5)) for _ in range(2))
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 6)).astype(np.float32)
    obs_a, rew_a = rollout(a, actions, seed=seed)
    obs_b, rew_b = rollout(b, actions, seed=seed)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    payloads = {a.reset(seed=s)[1]["payload"] for s in range(4)}
    assert len(payloads) == 4 and all(0.0 <= p <= 2.5 for p in payloads)
    a.close()
    b.close()


def test_v1_seeding_reproducible_and_payload_range():
    assert_seeded_rollouts_equal("FCRA-v1", steps=30, seed=7)
    with pytest.raises(ValueError, match="joint_speed"):
        FCRAEnv("FCRA-v1", joint_speed=0.0)
    with pytest.raises(ValueError, match="limit_band"):
        FCRAEnv("FCRA-v1", limit_band=1.0)


# -- FCRA-v2 --------------------------------------------------------------------------------
def test_v2_checker_passes_and_spaces():
    env = gymnasium.make("FCRA-v2", payload_range=(0.0, 2.5))
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 50 and env.unwrapped.control.action_repeat == 5
    assert env.action_space.shape == (6,) and env.observation_space.shape == (33,)
    assert env.metadata["render_fps"] == 10
    env.close()
    with pytest.raises(ValueError, match="action_repeat"):
        FCRAEnv("FCRA-v2", action_repeat=0)


def test_v2_step_is_five_v1_periods_and_reward_terms_add_up():
    """One v2 step replays five v1 steps on the same target: the same observation, and
    the terms are the means (tracking, limit) or sums (smoothness, diverged) of v1's."""
    v1, v2 = FCRAEnv("FCRA-v1", payload=1.0), FCRAEnv("FCRA-v2", payload=1.0)
    v1.reset(seed=4)
    v2.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(8):
        a = rng.uniform(-0.9, 0.9, 6).astype(np.float32)
        terms = []
        for _ in range(5):
            obs1, _, _, _, info1 = v1.step(a)
            terms.append([info1[k] for k in ShapedReward.TERMS])
        obs2, reward, terminated, truncated, info2 = v2.step(a)
        np.testing.assert_array_equal(obs2, obs1)
        tracking, smoothness, limit, diverged = np.array(terms).T
        assert info2["reward_tracking"] == pytest.approx(tracking.mean())
        assert info2["reward_smoothness"] == pytest.approx(smoothness.sum())
        assert info2["reward_limit"] == pytest.approx(limit.mean())
        assert info2["reward_diverged"] == 0.0 == diverged.sum()
        assert reward == pytest.approx(sum(info2[k] for k in ShapedReward.TERMS))
        assert info2["time"] == pytest.approx(info1["time"])
        assert not (terminated or truncated)
    v1.close()
    v2.close()


def test_v2_seeding_reproducible_and_linear_policy_solves_it():
    assert_seeded_rollouts_equal("FCRA-v2", steps=10, seed=9)
    env = gymnasium.make("FCRA-v2", payload=2.5)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        action = np.clip((obs[:6] + obs[12:18]) / np.deg2rad(49.0), -1, 1).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert truncated and info["time"] == pytest.approx(5.0, abs=0.03)
    assert info["is_success"] and info["max_joint_error"] < np.deg2rad(1.0)
    env.close()


# -- the versions as compositions of parts ---------------------------------------------------
def test_each_id_is_the_one_class_with_its_versions_parts():
    changed = {"FCRA-v0": ("reward", "action_weight", 0.02)}
    changed |= dict.fromkeys(["FCRA-v1", "FCRA-v2"], ("control", "joint_speed", 0.4))
    for env_id, version in VERSIONS.items():
        part, name, value = changed[env_id]
        env = gymnasium.make(env_id, **{name: value})
        base = env.unwrapped
        assert type(base) is FCRAEnv and base.version.name == env_id
        assert getattr(getattr(base.version, part), name) == value
        for part in ("task", "control", "observation", "reward"):
            template, bound = getattr(version, part), getattr(base.version, part)
            assert type(bound) is type(template) and bound is not template, (env_id, part)
        env.close()
    # the settings went to the env's copies of the parts, not to the templates
    assert VERSIONS["FCRA-v1"].control.joint_speed == 0.5
    assert VERSIONS["FCRA-v0"].reward.action_weight == 0.01
    with pytest.raises(TypeError, match=r"FCRA-v1 has no setting action_weight; .*joint_speed"):
        FCRAEnv("FCRA-v1", action_weight=0.1)
    with pytest.raises(ValueError, match="version must be one of"):
        FCRAEnv("FCRA-v3")


@settings(max_examples=4, deadline=None)
@given(repeat=st.integers(2, 4), amplitude=st.floats(0.05, 0.5))
def test_motor_velocities_held_for_several_periods_compose(repeat: int, amplitude: float):
    """Motor velocities held ``repeat`` periods, paid by FCRA-v1's reward (a composition no
    id registers), move the twin as ``repeat`` FCRA-v0 steps of that action."""
    custom = EnvVersion(
        "custom", Task(), MotorVelocities(action_repeat=repeat), MotorGoalObservation(),
        ShapedReward(),
    )  # fmt: skip
    composed, v0 = FCRAEnv(custom, payload=1.0), FCRAEnv(payload=1.0)
    assert composed.action_space.shape == (9,) and composed.observation_space.shape == (21,)
    assert composed.metadata["render_fps"] == round(50 / repeat)
    composed.reset(seed=3)
    v0.reset(seed=3)
    a = np.random.default_rng(repeat).uniform(-amplitude, amplitude, 9).astype(np.float32)
    for _ in range(repeat):
        obs0, *_, info0 = v0.step(a)
    obs, reward, *_, info = composed.step(a)
    assert info["time"] == info0["time"] == pytest.approx(repeat * 0.02)
    np.testing.assert_array_equal(info["true_joint_angles"], info0["true_joint_angles"])
    np.testing.assert_array_equal(obs, obs0)
    assert reward == sum(info[k] for k in ShapedReward.TERMS)
    assert info["reward_smoothness"] == pytest.approx(-0.01 * np.mean(a.astype(float) ** 2))
    composed.close()
    v0.close()
