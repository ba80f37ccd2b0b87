"""Demonstrations for the learner: transitions of a teacher baseline (DDPGfD-style).

The teacher (``planner``, which walks round every obstacle, or ``planner-step``, which steps over
the low ones; see ``hexsandbox.controllers.planner``) plans on the global map. Its actions, with a little
Gaussian noise so that the memory covers more than one path, are stored with the noise-free action
as the behaviour-cloning target: what the actor is taught to imitate at first and what the critic
first learns from. The learned policy sees only its height map, so it must then learn the rest by
itself (and, with ``label_every``, from the teacher's answers about the states it reaches itself).
"""

from __future__ import annotations

import numpy as np

from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.learning.buffer import ReplayBuffer


def collect_demonstrations(
    teacher: str,
    transitions: int,
    num_envs: int,
    noise: float,
    seed: int,
    reward: str,
    leg_controller: str,
    density: float | None,
    max_steps: int | None,
    maps: str = "random",
) -> tuple[ReplayBuffer, dict[str, float]]:
    """Run the ``teacher`` baseline (``"planner"`` or ``"planner-step"``) in ``num_envs`` worlds of
    fresh ``maps`` (``"random"`` or ``"families"``: ``HexapodNavVectorEnv``'s) until
    ``transitions`` are stored, each with the teacher's noise-free action as its
    behaviour-cloning target.

    Returns the demonstration memory and a summary (episodes, mean return, clash rate, targets per
    episode) for the run's metrics.
    """
    env = HexapodNavVectorEnv(num_envs, maps=maps, reward=reward, leg_controller=leg_controller,
                              density=density, max_steps=max_steps, seed=seed)  # fmt: skip
    planner = load_policy(teacher)
    rng = np.random.default_rng(seed)
    memory = ReplayBuffer(transitions, OBS_SIZE, ACT_SIZE)
    obs, _ = env.reset(seed=seed)
    returns, clashes, targets = [], [], []
    running = np.zeros(num_envs)
    while len(memory) < transitions:
        clean = planner.act(obs, env.state)
        action = np.clip(clean + noise * rng.standard_normal(clean.shape), -1.0, 1.0).astype(np.float32)
        next_obs, rew, terminated, truncated, info = env.step(action)
        keep = min(num_envs, transitions - len(memory))
        memory.add(obs[:keep], action[:keep], rew[:keep], info["final_obs"][:keep], terminated[:keep],
                   teacher=clean[:keep])  # fmt: skip
        running += rew
        for i in np.flatnonzero(terminated | truncated):
            returns.append(running[i])
            clashes.append(bool(terminated[i]))
            targets.append(int(info["targets_reached"][i]))
            running[i] = 0.0
        obs = next_obs
    env.close()
    summary = {
        "transitions": len(memory),
        "episodes": len(returns),
        "mean_return": float(np.mean(returns)) if returns else float("nan"),
        "clash_rate": float(np.mean(clashes)) if clashes else float("nan"),
        "targets_per_episode": float(np.mean(targets)) if targets else float("nan"),
    }
    return memory, summary
