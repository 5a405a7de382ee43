"""Learning baseline of ``FCRA-v2``: TD3 or PPO (stable-baselines3) against zero action and
DDMPC, and the environments' speed.

Run by hand (not by CI)::

    .venv/bin/python benchmarks/bench_rl.py                  # everything (see --help)
    .venv/bin/python benchmarks/bench_rl.py --part speed     # step cost and make_vec only
    .venv/bin/python benchmarks/bench_rl.py --quick          # tiny budget, a smoke test

Writes ``benchmarks/results/rl.json`` (a part that is not run keeps its earlier entry),
one ``benchmarks/results/rl_run_<algo>_<variant>_seed<s>.json`` per training run and
``docs/rl_learning_curve.png``. It measures

1. learning curves (``--part learn``): ``--algo`` over several seeds, each evaluated every
   ``--eval-every`` environment steps on the same held-out episodes (goals and seeds from a
   generator the training never uses; deterministic policy; one full 5 s episode each, 50
   ``FCRA-v2`` steps). The score is the final joint error ``||beta - beta*||_2`` (deg) at
   the end of the episode, averaged over the episodes. Two task variants: the payload fixed
   at 0.5 kg, and drawn per episode over 0-2.5 kg (``payload_range``; the held-out episodes
   then carry held-out payloads too). Each run's wall time and CPU time (the training
   process's own, evaluation included) are recorded; seeds run in ``--jobs`` processes, each
   on one thread;
2. on the same held-out episodes: the zero-action policy (the arm stays home), and DDMPC on
   twin datasets (6 payloads 0-2.5 kg, ``--samples`` each, collected into ``--data`` once)
   through the project's builders: ``fcra_sim.control.policies.selecting_mpc`` with the dataset
   nearest the true payload (the DSA's pick when it picks right) and
   ``fcra_sim.control.policies.fixed_mpc`` (one G from all datasets), each following a 2 s quintic
   move to the goal and then holding it, for the same 250 periods on the same twin state;
3. speed (``--part speed``): one ``FCRA-v2``, ``FCRA-v1`` and ``FCRA-v0`` step against the
   Arm layer's 20 ms periods it spans (``send_action`` + ``get_observation``; 5 for v2) in
   the same process, interleaved repeats, the median of the ratio within each repeat; and
   steps per second of ``gymnasium.make_vec`` (sync with 1 env, async with 2 and 4 worker
   processes) on random actions.

TD3 hyper-parameters (the default; ``TD3_KWARGS``, SB3 defaults otherwise, e.g. target
policy noise 0.2 clipped at 0.5, actor every second gradient step): one environment,
learning rate 1e-3 (actor and critic), replay buffer 2e5, 1000 random steps first, batch
256, gamma 0.95 (about 2 s ahead at 10 Hz), tau 0.005, one gradient step per environment
step, Gaussian exploration noise of std 0.1 (about 5 deg of target), two ReLU layers of 64,
no observation normalization (the observation is of order one by design), torch on one
thread. On this machine one gradient step costs about 14 ms of CPU (torch's per-call
overhead, nearly independent of batch and width at this size) against under 1 ms for an
``FCRA-v2`` step (``--part speed``), so the budget is set by gradient steps; at 50 Hz
(``FCRA-v1``) the same TD3 reached 15.6 deg after 40k steps (5 goals), at 10 Hz 5.1-5.5 deg
after 20k and 3.4 deg after 45k (10 goals; see ``fcra_sim.twin.env_parts.JointTargets``).

PPO hyper-parameters (``--algo ppo``; ``PPO_KWARGS``; not tuned on ``FCRA-v2``): 8
environments in one process (``DummyVecEnv``) behind ``VecNormalize`` (observations and
rewards, the usual wrapper for MuJoCo tasks; its statistics are frozen and applied at
evaluation), n_steps 256 (2048 samples per update), batch 256, 10 epochs, learning rate
3e-4, gamma 0.98, GAE lambda 0.95, clip 0.2, initial action std exp(-2) = 0.14 (about 7 deg
of target), two tanh layers of 64, torch on one thread.
"""

from __future__ import annotations

import os

# one core per training process (torch, numpy); set before they are imported
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import time
from pathlib import Path

import gymnasium
import numpy as np

import fcra_sim  # noqa: F401  (registers FCRA-v0, FCRA-v1 and FCRA-v2)
from fcra_sim.parallel import machine, map_jobs

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "rl.json"
FIGURE = ROOT / "docs" / "rl_learning_curve.png"
ENV_ID = "FCRA-v2"
EVAL_SEED = 20_261_216  # held-out goals, payloads and noise: a generator training never uses
FIXED_PAYLOAD = 0.5  # kg
VARIANTS = {"fixed": None, "range": (0.0, 2.5)}  # payload_range per variant (None: fixed)
N_ENVS = 8
PPO_KWARGS = {
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.98,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "policy_kwargs": {"log_std_init": -2.0, "net_arch": [64, 64]},
}
TD3_KWARGS = {
    "learning_rate": 1e-3,
    "buffer_size": 200_000,
    "learning_starts": 1000,
    "batch_size": 256,
    "gamma": 0.95,
    "tau": 0.005,
    "train_freq": 1,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": [64, 64]},
}
TD3_ACTION_NOISE = 0.1  # std of the Gaussian exploration noise, in normalized action
HYPER_PARAMETERS = {
    "ppo": PPO_KWARGS | {"n_envs": N_ENVS, "VecNormalize": True},
    "td3": TD3_KWARGS | {"n_envs": 1, "action_noise_std": TD3_ACTION_NOISE},
}


def env_kwargs(variant: str) -> dict:
    """``gymnasium.make`` keywords of a task variant."""
    prange = VARIANTS[variant]
    return {"payload": FIXED_PAYLOAD} if prange is None else {"payload_range": prange}


def held_out_episodes(n: int, variant: str) -> list[dict]:
    """``n`` reset seeds and options (goal [2n] rad, payload kg) no training episode uses."""
    env = gymnasium.make(ENV_ID)
    base = env.unwrapped
    rng = np.random.default_rng(EVAL_SEED)
    prange = VARIANTS[variant]
    episodes = []
    for i in range(n):
        goal = rng.uniform(-base.task.goal_range, base.task.goal_range, base.arm.n_joints)
        payload = FIXED_PAYLOAD if prange is None else float(rng.uniform(*prange))
        episodes.append({"seed": EVAL_SEED + i, "goal": goal, "payload": payload})
    env.close()
    return episodes


def reset_to(env: gymnasium.Env, episode: dict) -> np.ndarray:
    """Reset ``env`` to a held-out episode; its first observation."""
    options = {"goal": episode["goal"], "payload": episode["payload"]}
    return env.reset(seed=episode["seed"], options=options)[0]


def final_errors(env: gymnasium.Env, act, episodes: list[dict]) -> np.ndarray:
    """[n] final joint error (deg) of ``act(obs) -> action`` on each held-out episode."""
    errors = []
    for episode in episodes:
        obs, done = reset_to(env, episode), False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        errors.append(np.rad2deg(info["tracking_error"]))
    return np.array(errors)


def make_agent(algo: str, variant: str, seed: int):
    """The SB3 model of ``algo`` on ``variant`` and its observation preprocessing."""
    from stable_baselines3 import PPO, TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    kwargs = env_kwargs(variant)
    if algo == "ppo":
        vec = VecNormalize(
            make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed, env_kwargs=kwargs),
            gamma=PPO_KWARGS["gamma"],
        )
        model = PPO("MlpPolicy", vec, seed=seed, device="cpu", **PPO_KWARGS)
        return model, vec.normalize_obs
    env = make_vec_env(ENV_ID, n_envs=1, seed=seed, env_kwargs=kwargs)
    m = env.action_space.shape[0]
    noise = NormalActionNoise(np.zeros(m), np.full(m, TD3_ACTION_NOISE))
    model = TD3("MlpPolicy", env, seed=seed, device="cpu", action_noise=noise, **TD3_KWARGS)
    return model, lambda obs: obs


def run_file(algo: str, variant: str, seed: int) -> Path:
    """Where one training run keeps its learning curve (rewritten after every evaluation)."""
    return RESULTS.parent / f"rl_run_{algo}_{variant}_seed{seed}.json"


def train_job(job: tuple[str, str, int, int, int, int]) -> dict:
    """:func:`train` of ``(algo, variant, seed, steps, eval_every, n_goals)``, for the pool."""
    return train(*job)


def train(algo: str, variant: str, seed: int, steps: int, eval_every: int, n_goals: int) -> dict:
    """One training run: its learning curve on the held-out episodes, wall and CPU time,
    saved to :func:`run_file` after every evaluation (so a stopped run keeps its curve)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    episodes = held_out_episodes(n_goals, variant)
    model, prepare = make_agent(algo, variant, seed)
    eval_env = gymnasium.make(ENV_ID, **env_kwargs(variant))
    curve: list[dict] = []

    def evaluate() -> None:
        errors = final_errors(
            eval_env, lambda o: model.predict(prepare(o), deterministic=True)[0], episodes
        )
        curve.append(
            {
                "steps": int(model.num_timesteps),
                "wall_s": time.perf_counter() - wall0,
                "cpu_s": time.process_time() - cpu0,
                "final_error_deg": errors.tolist(),
                "final_error_deg_mean": float(errors.mean()),
            }
        )
        record = {
            "env": ENV_ID,
            "algorithm": algo,
            "variant": variant,
            "seed": seed,
            "steps_planned": steps,
        }
        run_file(algo, variant, seed).write_text(json.dumps(record | {"curve": curve}, indent=1))
        print(
            f"  {algo} {variant} seed {seed}: {model.num_timesteps:>7} steps, "
            f"final error {errors.mean():6.2f} deg ({time.perf_counter() - wall0:.0f} s)",
            flush=True,
        )

    class EvaluateEvery(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps - curve[-1]["steps"] >= eval_every:
                evaluate()
            return True

    evaluate()
    model.learn(total_timesteps=steps, callback=EvaluateEvery())
    if curve[-1]["steps"] != model.num_timesteps:
        evaluate()
    model.get_env().close()
    eval_env.close()
    return {"seed": seed, "curve": curve}


def twin_datasets(data_dir: Path, samples: int) -> list:
    """The DDMPC datasets (6 payloads, ``samples`` each) of today's twin, collected into the
    benchmark's own cache ``data_dir`` when missing or made by another twin version."""
    from fcra_sim import datasets
    from fcra_sim.datasets.collection import PAPER_PAYLOADS, CollectError, collect_payloads

    def collect(overwrite: bool) -> None:
        collect_payloads(
            PAPER_PAYLOADS, samples, data_dir, seed=0, jobs=1, overwrite=overwrite,
            show_progress=False,
        )  # fmt: skip

    try:
        collect(overwrite=False)
    except CollectError:
        collect(overwrite=True)
    return [d[:samples] for d in datasets.load_all(data_dir)]


def baselines(variant: str, n_goals: int, data: list) -> dict:
    """Final joint errors (deg) of zero action and DDMPC (on ``data``) on the held-out
    episodes."""
    from fcra_sim.control.policies import fixed_mpc, nearest, selecting_mpc
    from fcra_sim.loop import run
    from fcra_sim.reference import Reference

    episodes = held_out_episodes(n_goals, variant)
    env = gymnasium.make(ENV_ID, **env_kwargs(variant))
    zero = np.zeros(env.action_space.shape, np.float32)
    out = {"zero_action": final_errors(env, lambda _: zero, episodes).tolist()}
    samples = len(data[0])
    arm = env.unwrapped.arm
    selecting: dict[int, object] = {}
    pooled = fixed_mpc(data, arm.u_max, arm.dt)
    for name in ("ddmpc_dsa_nearest", "ddmpc_pooled"):
        errors = []
        for episode in episodes:
            reset_to(env, episode)
            if name == "ddmpc_pooled":
                policy = pooled
            else:
                index = nearest(data, episode["payload"])
                if index not in selecting:
                    selecting[index] = selecting_mpc(data, arm.u_max, arm.dt, initial_index=index)
                policy = selecting[index]
            start = arm.get_observation().joint_angles
            steps = env.spec.max_episode_steps * env.unwrapped.control.action_repeat  # periods
            ref = Reference.via_points(
                np.stack([start, episode["goal"]]), 2.0, arm.dt, total_time=steps * arm.dt
            )
            run(arm, policy, ref, steps=steps)
            errors.append(
                float(np.rad2deg(np.linalg.norm(arm.true_joint_angles() - episode["goal"])))
            )
        out[name] = errors
    env.close()
    print(f"  {variant}: " + ", ".join(f"{k} {np.mean(v):.2f} deg" for k, v in out.items()))
    return {"episodes": len(episodes), "samples_per_dataset": samples, "final_error_deg": out}


def step_cost(repeats: int = 41, steps: int = 200) -> dict:
    """Median ms of one env step (v2, v1, v0), of the Arm periods it spans on the same
    physics, and the median of their ratio per pair of runs.

    Each repeat runs ``steps`` env steps on random actions from ``reset(seed=0)``, then
    replays the motor commands the env sent (recorded once, untimed, on the same start:
    ``action_repeat`` of them per ``FCRA-v2`` step) through ``send_action`` +
    ``get_observation`` on the same twin from the same start: the same motion, so the
    ratio is what the env layer adds. The ratio is taken within each repeat, whose two
    runs follow each other within a fraction of a second, so that the machine's drifting
    speed (up to 2x between runs here) cancels; ``*_over_arm_range`` is its interquartile
    range over the repeats.
    """
    from fcra_sim.twin.env import FCRAEnv

    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {}
    envs = (
        ("v2", FCRAEnv("FCRA-v2", payload=1.0), 0.3),
        ("v1", FCRAEnv("FCRA-v1", payload=1.0), 0.3),
        ("v0", FCRAEnv("FCRA-v0", payload=1.0), 0.1),
    )
    med: dict[str, float | list[float]] = {}
    for name, env, low in envs:
        actions = rng.uniform(-low, low, (steps, *env.action_space.shape)).astype(np.float32)
        arm = env.arm
        sent = sent_commands(env, actions)
        for _ in range(repeats):
            env.reset(seed=0)
            t0 = time.perf_counter()
            for a in actions:
                env.step(a)
            times.setdefault(f"{name}_step", []).append((time.perf_counter() - t0) / steps * 1e3)
            env.reset(seed=0)
            t0 = time.perf_counter()
            for u in sent:
                arm.send_action(u)
                arm.get_observation()
            times.setdefault(f"{name}_arm_periods", []).append(
                (time.perf_counter() - t0) / steps * 1e3
            )
        med[f"{name}_periods_per_step"] = len(sent) / steps
        env.close()
    med |= {f"{k}_ms_median": float(np.median(v)) for k, v in times.items()}
    for name, *_ in envs:
        ratios = np.array(times[f"{name}_step"]) / np.array(times[f"{name}_arm_periods"])
        med[f"{name}_over_arm"] = float(np.median(ratios))
        med[f"{name}_over_arm_range"] = np.percentile(ratios, [25, 75]).round(3).tolist()
    return med


def sent_commands(env: gymnasium.Env, actions: np.ndarray) -> np.ndarray:
    """[T k, 3n] motor commands (rad/s) ``env`` sends on ``actions`` [T, m] from
    ``reset(seed=0)`` (k Arm periods per step)."""
    arm = env.unwrapped.arm
    sent: list[np.ndarray] = []
    send = arm.send_action

    def record(u: np.ndarray) -> None:
        sent.append(np.array(u, dtype=float))
        send(u)

    arm.send_action = record
    env.reset(seed=0)
    for a in actions:
        env.step(a)
    del arm.send_action
    return np.array(sent)


def vector_throughput(steps: int = 2000) -> dict:
    """Environment steps per second of ``gymnasium.make_vec`` on random actions."""
    out = {}
    for mode, n in (("sync", 1), ("async", 2), ("async", 4)):
        envs = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode=mode)
        envs.reset(seed=0)
        envs.action_space.seed(0)
        actions = [envs.action_space.sample() for _ in range(steps // n)]
        t0 = time.perf_counter()
        for a in actions:
            envs.step(a)
        out[f"{mode}_{n}"] = n * len(actions) / (time.perf_counter() - t0)
        envs.close()
    return out


BASELINE_STYLE = {
    "zero_action": {"color": "k", "linestyle": "--"},
    "ddmpc_dsa_nearest": {"color": "C3", "linestyle": ":"},
    "ddmpc_pooled": {"color": "C4", "linestyle": "-."},
}


def plot(results: dict) -> None:
    """The learning curves with the baselines, one panel per task variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learn = results["learn"]  # in the variants' order (report)
    fig, axes = plt.subplots(1, len(learn), figsize=(5.5 * len(learn), 4), sharey=True)
    for ax, (variant, res) in zip(np.atleast_1d(axes), learn.items(), strict=True):
        for run in res["runs"]:
            steps = [p["steps"] for p in run["curve"]]
            errors = [p["final_error_deg_mean"] for p in run["curve"]]
            ax.plot(steps, errors, marker=".", label=f"{res['algorithm']} seed {run['seed']}")
        base = results.get("baselines", {}).get(variant, {"final_error_deg": {}})
        for name, errors in base["final_error_deg"].items():
            ax.axhline(np.mean(errors), label=name, **BASELINE_STYLE[name])
        ax.set_yscale("log")
        ax.set_xlabel("environment steps")
        title = f"payload {FIXED_PAYLOAD} kg" if VARIANTS[variant] is None else "payload 0-2.5 kg"
        ax.set_title(f"{ENV_ID}, {title}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    goals = len(res["runs"][0]["curve"][0]["final_error_deg"])
    np.atleast_1d(axes)[0].set_ylabel(f"final joint error, deg ({goals} held-out goals)")
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    print(f"wrote {FIGURE}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--part",
        choices=["learn", "speed", "baselines", "report", "all"],
        default="all",
        help="baselines: zero action and DDMPC only; report: the JSON and figure from the "
        "run files and baselines already there",
    )
    parser.add_argument("--variant", choices=[*VARIANTS, "both"], default="both")
    parser.add_argument("--algo", choices=list(HYPER_PARAMETERS), default="td3")
    parser.add_argument("--steps", type=int, default=30_000, help="env steps per run")
    parser.add_argument("--seeds", type=int, default=3, help="PPO runs per variant")
    parser.add_argument("--eval-every", type=int, default=20_000, help="env steps")
    parser.add_argument("--goals", type=int, default=10, help="held-out episodes")
    parser.add_argument("--jobs", type=int, default=2, help="PPO runs at a time (processes)")
    parser.add_argument("--data", type=Path, default=ROOT / "out" / "rl" / "data")
    parser.add_argument("--samples", type=int, default=6000, help="per DDMPC dataset")
    parser.add_argument("--quick", action="store_true", help="2k steps, 1 seed, 2 goals")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.seeds, args.eval_every, args.goals = 2048, 1, 1024, 2
    variants = list(VARIANTS) if args.variant == "both" else [args.variant]
    results: dict = {}
    load = os.getloadavg()[0]
    if args.part in ("speed", "all"):
        results["speed"] = {
            "machine": machine(),
            "load_average_1min_at_start": load,
            "step_cost": step_cost(),
            "make_vec_steps_per_s": vector_throughput(),
        }
        print(json.dumps(results["speed"], indent=2))
    if args.part in ("learn", "all"):
        update_baselines(variants, args)
        jobs = [
            (args.algo, v, s, args.steps, args.eval_every, args.goals)
            for v in variants
            for s in range(args.seeds)
        ]
        map_jobs(train_job, jobs, workers=args.jobs)
    if args.part == "baselines":
        update_baselines(variants, args)
    if args.part in ("learn", "report", "all"):
        update_results(report(args.algo, variants, load))
        plot(json.loads(RESULTS.read_text()))
    update_results(results)
    print(f"wrote {RESULTS}")


def update_baselines(variants: list[str], args: argparse.Namespace) -> None:
    """Compute the baselines of ``variants`` and merge them into the results file."""
    previous = json.loads(RESULTS.read_text()).get("baselines", {}) if RESULTS.exists() else {}
    data = twin_datasets(args.data, args.samples)
    base = {v: baselines(v, args.goals, data) for v in variants}
    update_results({"baselines": previous | base})


def update_results(parts: dict) -> None:
    """Merge ``parts`` into the results file as it is now (another part may be running)."""
    merged = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    RESULTS.write_text(json.dumps(merged | parts, indent=2))


def report(algo: str, variants: list[str], load: float) -> dict:
    """The ``learn`` part from the run files of ``algo`` (finished or stopped runs) for
    ``variants``, over the results file's other variants (``--variant fixed`` then ``--variant
    range`` keep both); ``load``: the 1-minute load average when the command started."""
    learn = json.loads(RESULTS.read_text()).get("learn", {}) if RESULTS.exists() else {}
    for v in variants:
        runs = [
            json.loads(path.read_text())
            for path in sorted(RESULTS.parent.glob(f"rl_run_{algo}_{v}_seed*.json"))
        ]
        learn[v] = {
            "machine": machine(),
            "load_average_1min_at_start": load,
            "env": ENV_ID,
            "env_kwargs": env_kwargs(v),
            "algorithm": algo,
            "hyper_parameters": HYPER_PARAMETERS[algo],
            "runs": runs,
        }
    return {"learn": {v: learn[v] for v in VARIANTS if v in learn}}


if __name__ == "__main__":
    main()
