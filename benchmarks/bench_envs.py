"""Raw steps/s of each SeCBAD MuJoCo task and maze against its base gymnasium(-robotics) env (prints; asserts nothing).

The goal is a context-machinery overhead under 10%. Both envs run the same random actions without
TimeLimit wrappers; terminated Ant episodes are reset (resets are timed too, equally for both).

Usage: ``python benchmarks/bench_envs.py [--steps 20000] [--rounds 3]``
"""

import argparse
import time

import gymnasium as gym
import gymnasium_robotics
import numpy as np

import envs  # noqa: F401  (registers the ids)

gym.register_envs(gymnasium_robotics)

PAIRS = {
    "SeCBAD-AntDir-v0": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "SeCBAD-AntVel-v0": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "SeCBAD-CheetahDir-v0": ("HalfCheetah-v5", {}),
    "SeCBAD-CheetahVel-v0": ("HalfCheetah-v5", {}),
    "SeCBAD-CheetahGoal-v0": ("HalfCheetah-v5", {"exclude_current_positions_from_observation": False}),
    "SeCBAD-PointMaze-v0": ("PointMaze_UMaze-v3", {"continuing_task": True, "reset_target": False}),
    "SeCBAD-AntMaze-v0": (
        "AntMaze_UMaze-v5",
        {"continuing_task": True, "reset_target": False, "include_cfrc_ext_in_observation": False},
    ),
}


def steps_per_second(env: gym.Env, actions: np.ndarray) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, _, _ = env.step(action)
        if terminated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=3, help="alternating timed rounds; the best of each is kept")
    args = parser.parse_args()
    print(f"{'task':<24}{'base':<16}{'base steps/s':>14}{'task steps/s':>14}{'overhead':>10}")
    for task_id, (base_id, base_kwargs) in PAIRS.items():
        task = gym.make(task_id).unwrapped
        base = gym.make(base_id, **base_kwargs).unwrapped
        actions = np.random.default_rng(0).uniform(-1, 1, (args.steps,) + task.action_space.shape).astype(np.float32)
        base_rate, task_rate = 0.0, 0.0
        for _ in range(args.rounds):
            base_rate = max(base_rate, steps_per_second(base, actions))
            task_rate = max(task_rate, steps_per_second(task, actions))
        print(f"{task_id:<24}{base_id:<16}{base_rate:>14.0f}{task_rate:>14.0f}{base_rate / task_rate - 1:>10.1%}")


if __name__ == "__main__":
    main()
