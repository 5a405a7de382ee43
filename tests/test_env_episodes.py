"""Seeded episodes of FCRA-v0, FCRA-v1 and FCRA-v2 replayed against a recording of them.

``tests/data/env_episodes.npz`` holds, per case, two episodes of seeded random actions from
``reset(seed)`` through ``gymnasium.make`` (so with the id's time limit): every observation,
reward, termination, truncation and ``info`` entry. The envs must reproduce them exactly
(bit for bit), on the payloads 0 and 2.5 kg, a payload range, and diverging simulations.
Rewrite the recording only when an episode is meant to change:
``.venv/bin/python tests/test_env_episodes.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest

import fcra_sim  # noqa: F401  (registers FCRA-v0, FCRA-v1 and FCRA-v2)

RECORDING = Path(__file__).parent / "data" / "env_episodes.npz"
STEPS = 120
"""Steps per episode at most (FCRA-v2's time limit ends its episodes at 50)."""

CASES: dict[str, tuple[str, dict[str, Any], float, float | None]] = {
    # name: (id, gymnasium.make keywords, action amplitude, diverging timestep in s)
    "v0_light": ("FCRA-v0", {"payload": 0.0}, 0.3, None),
    "v0_heavy": ("FCRA-v0", {"payload": 2.5}, 0.3, None),
    "v0_range": ("FCRA-v0", {"payload_range": (0.0, 2.5)}, 1.0, None),  # ends at a limit
    "v0_diverging": ("FCRA-v0", {"terminate_on_limit": False}, 1.0, 0.01),
    "v1_light": ("FCRA-v1", {"payload": 0.0}, 1.0, None),
    "v1_heavy": ("FCRA-v1", {"payload": 2.5}, 1.0, None),
    "v1_range": ("FCRA-v1", {"payload_range": (0.0, 2.5)}, 1.0, None),
    "v1_diverging": ("FCRA-v1", {"payload": 2.5}, 1.0, 0.02),
    "v2_light": ("FCRA-v2", {"payload": 0.0}, 1.0, None),
    "v2_heavy": ("FCRA-v2", {"payload": 2.5}, 1.0, None),
    "v2_range": ("FCRA-v2", {"payload_range": (0.0, 2.5)}, 1.0, None),
    "v2_diverging": ("FCRA-v2", {"payload": 2.5}, 1.0, 0.012),  # also within a step
}
"""The diverging timestep is a MuJoCo timestep too long for the twin, set on the built
model after each reset (a config with it is refused), so the simulation diverges within the
episode."""


def record(case: str) -> dict[str, np.ndarray]:
    """Two episodes of ``case``, keyed ``"<case>.<episode>.<field>"``: ``obs`` [T+1, d],
    ``reward``, ``terminated``, ``truncated`` [T], and ``info.<key>`` [T+1, ...] (row 0 is
    the reset's)."""
    env_id, kwargs, amplitude, diverging_timestep = CASES[case]
    env = gymnasium.make(env_id, **kwargs)
    out: dict[str, np.ndarray] = {}
    for episode, seed in enumerate((11, 12)):
        obs, info = env.reset(seed=seed)
        if diverging_timestep is not None:
            env.unwrapped.arm.model.opt.timestep = diverging_timestep
        rng = np.random.default_rng(seed)
        actions = rng.uniform(-amplitude, amplitude, (STEPS, *env.action_space.shape))
        rows: dict[str, list[Any]] = {"obs": [obs], "reward": [], "terminated": [], "truncated": []}
        infos = [info]
        for a in actions.astype(np.float32):
            obs, reward, terminated, truncated, info = env.step(a)
            for name, value in zip(rows, (obs, reward, terminated, truncated), strict=True):
                rows[name].append(value)
            infos.append(info)
            if terminated or truncated:
                break
        prefix = f"{case}.{episode}."
        out |= {prefix + name: np.array(values) for name, values in rows.items()}
        out |= {prefix + "info." + key: np.array([i[key] for i in infos]) for key in infos[0]}
    env.close()
    return out


@pytest.fixture(scope="module")
def recording() -> dict[str, np.ndarray]:
    with np.load(RECORDING) as data:
        return dict(data)


@pytest.mark.filterwarnings("ignore:.*diverged")
@pytest.mark.parametrize("case", CASES)
def test_seeded_episodes_replay_exactly(case: str, recording: dict[str, np.ndarray]):
    expected = {k: v for k, v in recording.items() if k.startswith(case + ".")}
    assert expected, f"{RECORDING} has no case {case!r}"
    actual = record(case)
    assert sorted(actual) == sorted(expected)
    for key, value in expected.items():
        np.testing.assert_array_equal(actual[key], value, err_msg=key)
    if CASES[case][3] is not None:  # the diverging cases do diverge, and that ends their episodes
        for e in (0, 1):
            assert expected[f"{case}.{e}.info.diverged"][-1], e
            assert expected[f"{case}.{e}.terminated"][-1], e


if __name__ == "__main__":
    import warnings

    warnings.simplefilter("ignore")
    episodes: dict[str, np.ndarray] = {}
    for name in CASES:
        episodes |= record(name)
    RECORDING.parent.mkdir(exist_ok=True)
    np.savez_compressed(RECORDING, **episodes)
    print(f"{RECORDING}: {len(episodes)} arrays, {RECORDING.stat().st_size / 1e3:.0f} kB")
