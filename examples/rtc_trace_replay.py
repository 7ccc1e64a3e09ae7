"""GCC on a shipped RTC trace against the trace's capacity (prints a QoE summary, writes a PNG).

Replays ``envs/rtc/trace_files/staircase.json`` (3 -> 1 -> 0.5 -> 2 -> 4 Mbit/s, 15 s each, RTT
80/80/200/40/120 ms) in SeCBAD-RTC-v0 with Google Congestion Control and, optionally, a trained
model, and draws the target bitrates against the capacity, the one-way delay and the loss rate, as
in the paper's RTC case study. With ``--model ALGO:PATH`` the model runs on the same trace.

Usage: ``python examples/rtc_trace_replay.py [--trace PATH] [--model secbad_ppo:logs/...zip] [--out rtc_trace.png]``
"""

import argparse
import pathlib
from typing import Dict, List

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402,F401  (registers the ids)
from envs.rtc.gcc import GCCPolicy  # noqa: E402
from envs.rtc.make_traces import TRACE_FOLDER  # noqa: E402

KEYS = ("capacity", "target_rate", "receive_rate", "delay", "loss_rate", "rtt")


def replay(env: gym.Env, policy, n_steps: int) -> Dict[str, np.ndarray]:
    """One episode of ``n_steps`` steps; per-step info values of :data:`KEYS` and the rewards."""
    observation, _ = env.reset(seed=0)
    state, start = None, True
    rows: Dict[str, List[float]] = {key: [] for key in KEYS + ("reward",)}
    for _ in range(n_steps):
        action, state = policy.predict(observation, state=state, episode_start=np.array([start]), deterministic=True)
        observation, reward, _, _, info = env.step(action)
        start = False
        for key in KEYS:
            rows[key].append(info[key])
        rows["reward"].append(reward)
    return {key: np.array(values) for key, values in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trace", default=str(TRACE_FOLDER / "staircase.json"), help="AlphaRTC JSON or MahiMahi trace")
    parser.add_argument("--model", help="ALGO:PATH of a model trained on SeCBAD-RTC-v0")
    parser.add_argument("--out", default="rtc_trace.png")
    args = parser.parse_args()

    probe = gym.make("SeCBAD-RTC-v0", trace=args.trace)
    n_steps = int(round(probe.unwrapped.traces[0].total_duration / probe.unwrapped.step_s)) - 1
    runs = {}
    env = gym.make("SeCBAD-RTC-v0", trace=args.trace, max_episode_steps=n_steps + 1)
    runs["gcc"] = replay(env, GCCPolicy(env), n_steps)
    if args.model:
        from sb3_secbad import ALGOS

        algo, path = args.model.split(":", 1)
        model = ALGOS[algo].load(path, device="cpu")
        from rl_zoo3.utils import get_wrapper_class

        from sb3_secbad.zoo import zoo_entries

        model_env = gym.make("SeCBAD-RTC-v0", trace=args.trace, max_episode_steps=n_steps + 1)
        # the observation wrapper the algorithm trains with: its zoo entry's env_wrapper
        wrapper = get_wrapper_class(zoo_entries(algo)["SeCBAD-RTC-v0"])
        if wrapper is not None:
            model_env = wrapper(model_env)
        runs[algo] = replay(model_env, model, n_steps)

    seconds = (np.arange(n_steps) + 1) * probe.unwrapped.step_s
    figure, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    first = next(iter(runs.values()))
    axes[0].step(seconds, first["capacity"] / 1e3, where="post", color="k", lw=2, label="capacity")
    print(f"{pathlib.Path(args.trace).name}: {n_steps} steps")
    print(f"{'sender':<14}{'return':>9}{'recv kbps':>11}{'delay ms':>10}{'loss %':>8}{'util %':>8}")
    for name, run in runs.items():
        axes[0].plot(seconds, run["target_rate"] / 1e3, lw=1, label=f"{name}: target")
        axes[1].plot(seconds, run["delay"] * 1e3, lw=1, label=name)
        axes[2].plot(seconds, run["loss_rate"] * 100, lw=1, label=name)
        print(
            f"{name:<14}{run['reward'].sum():>9.1f}{run['receive_rate'].mean() / 1e3:>11.0f}{run['delay'].mean() * 1e3:>10.0f}"
            f"{run['loss_rate'].mean() * 100:>8.2f}{(run['receive_rate'] / run['capacity']).mean() * 100:>8.1f}"
        )
    axes[1].plot(seconds, first["rtt"] / 2 * 1e3, "k--", lw=1, label="RTT / 2")
    axes[0].set_ylabel("kbit/s")
    axes[0].set_yscale("log")
    axes[1].set_ylabel("one-way delay (ms)")
    axes[1].set_yscale("log")
    axes[2].set_ylabel("loss (%)")
    axes[2].set_xlabel("time (s)")
    for axis in axes:
        axis.legend(fontsize=8, loc="upper right")
    figure.tight_layout()
    figure.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
