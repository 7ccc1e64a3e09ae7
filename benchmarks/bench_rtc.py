"""SeCBAD-RTC-v0: emulator speed and the GCC baseline's QoE against two reference senders (prints;
asserts nothing).

1. Steps/s on one core with random actions, for 200 ms and 60 ms monitor intervals, the bare env and
   the env as ``gymnasium.make`` returns it (goal: 2,000 steps/s at 200 ms, so that training is bound
   by the learner, not the emulator). The first call compiles the link model (numba, cached on
   disk); it is not timed.
2. Mean episode reward and QoE (receive rate, one-way delay, loss, link utilisation; means over the
   steps of an episode, then over episodes) over ``--episodes`` seeded episodes of sampled contexts,
   for GCC, a constant 1 Mbit/s sender and an oracle that sends at the current segment's true
   capacity (it learns the segment from the previous step's info, so it is one step late at changes).

Usage: ``python benchmarks/bench_rtc.py [--steps 20000] [--episodes 20]``
"""

import argparse
import time
from typing import Callable, Dict

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401  (registers the ids)
from envs.rtc.gcc import GCCPolicy

QOE_KEYS = ("receive_rate", "delay", "loss_rate", "utilization")


def steps_per_second(env: gym.Env, n_steps: int) -> float:
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, 1)).astype(np.float32)
    env.reset(seed=0)
    env.step(actions[0])  # compile outside the timing
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - start)


def run_sender(name: str, choose: Callable, episodes: int) -> Dict[str, float]:
    """Mean reward and QoE of a sender ``choose(env, observation, info, start) -> action``."""
    env = gym.make("SeCBAD-RTC-v0")
    returns, qoe = [], {key: [] for key in QOE_KEYS}
    for episode in range(episodes):
        observation, info = env.reset(seed=1000 + episode)
        rewards, steps, start, done = [], {key: [] for key in QOE_KEYS}, True, False
        while not done:
            action = choose(env, observation, info, start)
            observation, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
            for key in QOE_KEYS:
                steps[key].append(info[key])
            start, done = False, terminated or truncated
        returns.append(np.sum(rewards))
        for key in QOE_KEYS:
            qoe[key].append(np.mean(steps[key]))
    return {
        "name": name,
        "return": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        **{k: float(np.mean(v)) for k, v in qoe.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)

    print(f"{'env':<34}{'steps/s':>10}")
    for step_ms in (200.0, 60.0):
        bare = gym.make("SeCBAD-RTC-v0", step_ms=step_ms).unwrapped
        wrapped = gym.make("SeCBAD-RTC-v0", step_ms=step_ms)
        print(f"{f'bare, {step_ms:.0f} ms steps':<34}{steps_per_second(bare, args.steps):>10.0f}")
        print(f"{f'gymnasium.make, {step_ms:.0f} ms steps':<34}{steps_per_second(wrapped, args.steps):>10.0f}")

    gcc: Dict[int, GCCPolicy] = {}

    def gcc_sender(env, observation, info, start):
        policy = gcc.setdefault(id(env), GCCPolicy(env))
        return policy.predict(observation, episode_start=np.array([start]))[0]

    def constant_sender(env, observation, info, start):
        return env.unwrapped.action_from_bitrate(1e6)

    def oracle_sender(env, observation, info, start):
        capacity, _ = env.unwrapped.conditions_from_context(info["latent_context"])
        return env.unwrapped.action_from_bitrate(capacity)

    rows = [
        run_sender("GCC", gcc_sender, args.episodes),
        run_sender("constant 1 Mbit/s", constant_sender, args.episodes),
        run_sender("oracle (true capacity)", oracle_sender, args.episodes),
    ]
    print(f"\n{args.episodes} episodes of 200 steps (40 s), seeds 1000..{999 + args.episodes}")
    print(f"{'sender':<26}{'return':>9}{'std':>8}{'recv kbps':>11}{'delay ms':>10}{'loss %':>8}{'util %':>8}")
    for row in rows:
        print(
            f"{row['name']:<26}{row['return']:>9.1f}{row['return_std']:>8.1f}{row['receive_rate'] / 1e3:>11.0f}"
            f"{row['delay'] * 1e3:>10.0f}{row['loss_rate'] * 100:>8.2f}{row['utilization'] * 100:>8.1f}"
        )


if __name__ == "__main__":
    main()
