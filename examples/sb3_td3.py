"""Train Stable-Baselines3's TD3 on ``hexsandbox/HexapodNav-v0``, then evaluate it.

    python examples/sb3_td3.py                          # 3000 steps, then 2 x 10 evaluation episodes
    python examples/sb3_td3.py --timesteps 20000 --save td3_hexapod.zip
    python examples/sb3_td3.py --leg-controller exact   # closed-form IK instead of the learned LLC

What it shows: the env is an ordinary Gymnasium env — ``import hexsandbox`` registers it, ``gym.make``
builds it, and an off-the-shelf agent (TD3, ``MlpPolicy`` on the 1759-number observation) trains on
it without any glue. It then walks the trained actor (no exploration noise) on held-out random maps
and prints, next to the same figures for uniformly random actions:

- the mean episode return (eq. 1 of the paper, the env's default reward),
- the targets reached per episode (``info["targets_reached"]`` at the episode's end),
- the clash rate: the share of episodes that ended on ``"collision"``, ``"fall"`` or ``"unsafe"``
  (``info["event"]``) rather than at the 200-step limit.

A few thousand steps teach TD3 little (the project's own trainer, ``hexsandbox train``, adds
demonstrations and a foothold term to get a walking policy): the point is the plumbing. Each
episode of random actions ends on a clash within a few steps, so a few thousand steps are several
hundred episodes on several hundred random maps.

Time on a 2-core CPU: the gradient steps are most of it (one per env step after the first 500; an
env step is about 5 ms). The default run is about 2 minutes on an idle machine (estimated from
300-step runs); on one shared with other jobs (load 4-8) it took 19 minutes (9 of CPU) on
2026-12-16, and then printed::

    random actions: mean return -20.067, targets reached 0.00 per episode, clash rate 1.00 ...
    TD3: mean return -15.669, targets reached 0.00 per episode, clash rate 0.80 ...
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

import hexsandbox  # registers hexsandbox/HexapodNav-v0

CLASHES = ("collision", "fall", "unsafe")


def evaluate(env: gym.Env, act, episodes: int, seed: int) -> dict:
    """Run ``act(obs) -> action`` for ``episodes`` episodes; return, targets and how each ended."""
    returns, targets, endings = [], [], Counter()
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
        targets.append(info["targets_reached"])
        endings[info["event"] if terminated else "time limit"] += 1
    return {
        "return": float(np.mean(returns)),
        "targets": float(np.mean(targets)),
        "clash_rate": sum(endings[e] for e in CLASHES) / episodes,
        "endings": dict(endings),
    }


def report(name: str, r: dict, episodes: int) -> None:
    endings = ", ".join(f"{e} {n}" for e, n in sorted(r["endings"].items()))
    print(
        f"{name}: mean return {r['return']:.3f}, targets reached {r['targets']:.2f} per episode, "
        f"clash rate {r['clash_rate']:.2f} over {episodes} episodes ({endings})"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=3000, help="training steps (default 3000)")
    p.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes (default 10)")
    p.add_argument("--leg-controller", default="learned", help="learned (the shipped LLC) or exact")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save", metavar="PATH", help="save the trained model here (SB3 .zip)")
    args = p.parse_args(argv)

    env = gym.make(hexsandbox.ENV_ID, leg_controller=args.leg_controller)
    noise = NormalActionNoise(np.zeros(6), 0.2 * np.ones(6))
    model = TD3(
        "MlpPolicy",
        env,
        action_noise=noise,
        buffer_size=max(args.timesteps, 1),  # 1759 floats per observation: size the buffer to the run
        learning_starts=min(500, args.timesteps // 4),
        batch_size=128,  # the paper's batch; two hidden layers of 256 keep a CPU run short
        policy_kwargs={"net_arch": [256, 256]},
        seed=args.seed,
        device="cpu",
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    print(f"trained TD3 for {args.timesteps} steps in {time.perf_counter() - t0:.0f} s")
    if args.save:
        model.save(args.save)
        print(f"saved the model to {args.save}")

    eval_env = gym.make(hexsandbox.ENV_ID, leg_controller=args.leg_controller)
    eval_seed = 10_000 + args.seed  # maps the training never drew from
    eval_env.action_space.seed(eval_seed)
    for name, act in (
        ("random actions", lambda obs: eval_env.action_space.sample()),
        ("TD3", lambda obs: model.predict(obs, deterministic=True)[0]),  # no exploration noise
    ):
        report(name, evaluate(eval_env, act, args.eval_episodes, eval_seed), args.eval_episodes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
