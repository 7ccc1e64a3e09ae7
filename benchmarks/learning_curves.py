"""Learning curves of secbad_ppo, varibad_ppo and ppo on one task, same budget, seed and PPO
settings (prints progress, writes evaluations and a plot; asserts nothing).

Each algorithm is evaluated every ``--eval-freq`` steps on ``--eval-episodes`` seeded episodes
(SB3's EvalCallback; SeCBAD-family models evaluate with the trajectory posterior, as at test time).

Usage:
  python benchmarks/learning_curves.py train --algo secbad_ppo --steps 1000000 --out logs/curves
  python benchmarks/learning_curves.py plot --out logs/curves
  python benchmarks/learning_curves.py plot --zoo logs --env SeCBAD-RTC-v0 --out docs/results/rtc_1M

``detection --tb FOLDER --env E --out DIR`` draws, from the TensorBoard logs of rl-zoo3 runs
(``train.py -tb FOLDER``), the detection F1 on effective changes during training: the trajectory
posterior that ``predict`` uses (``eval_trajectory_posterior/``, held-out episodes) against the
rollout source's (``rollout_<source>_posterior/``).

``plot --zoo FOLDER`` draws the evaluations of rl-zoo3 runs instead (``train.py --eval-freq N``
writes ``FOLDER/<algo>/<env>_<id>/evaluations.npz``; the latest run of each algorithm is drawn).
"""

import argparse
import json
import pathlib
import time

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_secbad import ALGOS

#: the PPO settings every algorithm shares (the paper's, with 8 envs x 256 steps per update)
PPO_SETTINGS = dict(
    learning_rate=7e-4,
    n_steps=256,
    batch_size=512,
    n_epochs=4,
    gamma=0.97,
    gae_lambda=0.9,
    clip_range=0.1,
    ent_coef=0.01,
    vf_coef=0.5,
    max_grad_norm=0.5,
)


class ProgressPrinter(BaseCallback):
    """One line every ``every`` steps: steps, steps/s, last evaluation."""

    def __init__(self, every: int, evaluation: EvalCallback):
        super().__init__()
        self.every, self.evaluation, self.start = every, evaluation, time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every < self.training_env.num_envs:
            rate = self.num_timesteps / (time.time() - self.start)
            print(
                f"{self.num_timesteps:>9} steps  {rate:7.0f} steps/s  last eval {self.evaluation.last_mean_reward:9.1f}",
                flush=True,
            )
        return True


def make_env(algo: str, env_id: str, n_envs: int, seed: int):
    wrapper = envs.PreviousRewardObservation if algo in ("secbad_ppo", "varibad_ppo") else None
    if algo == "oracle_ppo":
        wrapper = envs.OracleContextObservation
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, wrapper_class=wrapper)


def train(args) -> None:
    torch.set_num_threads(args.threads)
    out = pathlib.Path(args.out) / args.algo
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(args.algo, args.env, args.n_envs, args.seed)
    eval_env = make_env(args.algo, args.env, 5, args.seed + 1000)
    if args.algo in ("secbad_ppo", "varibad_ppo"):
        model = ALGOS[args.algo]("SeCBADPolicy", env, seed=args.seed, **PPO_SETTINGS)
    else:
        policy_kwargs = dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), activation_fn=torch.nn.Tanh)
        model = ALGOS[args.algo]("MlpPolicy", env, seed=args.seed, policy_kwargs=policy_kwargs, **PPO_SETTINGS)
    evaluation = EvalCallback(
        eval_env,
        n_eval_episodes=args.eval_episodes,
        eval_freq=max(args.eval_freq // args.n_envs, 1),
        log_path=str(out),
        best_model_save_path=None,
        deterministic=True,
        verbose=0,
    )
    start = time.time()
    model.learn(args.steps, callback=[evaluation, ProgressPrinter(50_000, evaluation)])
    model.save(out / "final_model")
    summary = {
        "algo": args.algo,
        "env": args.env,
        "steps": args.steps,
        "seed": args.seed,
        "minutes": (time.time() - start) / 60,
    }
    data = np.load(out / "evaluations.npz")
    summary["final_mean_return"] = float(data["results"][-1].mean())
    summary["best_mean_return"] = float(data["results"].mean(axis=1).max())
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary), flush=True)


def plot(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = pathlib.Path(args.out)
    if args.zoo:
        runs = {}
        for path in pathlib.Path(args.zoo).glob(f"*/{args.env}_*/evaluations.npz"):
            run_id = int(path.parent.name.rsplit("_", 1)[1])
            if run_id >= runs.get(path.parent.parent.name, (0, None))[0]:
                runs[path.parent.parent.name] = (run_id, path)
        paths = [path for _, path in sorted(runs.values(), key=lambda item: item[1].parent.parent.name)]
    else:
        paths = sorted(root.glob("*/evaluations.npz"))
    if not paths:
        raise SystemExit(f"no evaluations.npz under {args.zoo or root}")
    root.mkdir(parents=True, exist_ok=True)
    figure, axis = plt.subplots(figsize=(7, 4))
    for path in paths:
        name = path.parent.parent.name if args.zoo else path.parent.name
        data = np.load(path)
        mean, std = data["results"].mean(axis=1), data["results"].std(axis=1)
        axis.plot(data["timesteps"], mean, label=name)
        axis.fill_between(data["timesteps"], mean - std, mean + std, alpha=0.2)
        print(f"{name:<14} final {mean[-1]:9.1f}  best {mean.max():9.1f}")
    axis.set_xlabel("environment steps")
    axis.set_ylabel("mean evaluation return")
    axis.set_title(args.env)
    axis.legend()
    figure.tight_layout()
    figure.savefig(root / "learning_curves.png", dpi=120)
    print(f"wrote {root / 'learning_curves.png'}")


def detection(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = sorted(pathlib.Path(args.tb, args.env).glob("*"))
    if not runs:
        raise SystemExit(f"--tb: no TensorBoard runs under {pathlib.Path(args.tb, args.env)}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for index, run in enumerate(runs):
        events = EventAccumulator(str(run))
        events.Reload()
        tags = events.Tags()["scalars"]
        rollout = next((tag for tag in tags if tag.startswith("rollout_") and tag.endswith("/f1_effective")), None)
        source = rollout.split("/")[0][len("rollout_") : -len("_posterior")] if rollout else "?"
        # VariBAD is the one-segment-per-episode source; the SeCBAD runs are named by their source
        label = "varibad_ppo" if source == "episode" else f"secbad_ppo ({source} source)"
        label = f"{label}, {run.name}"
        for axis, tag in zip(axes, ("eval_trajectory_posterior/f1_effective", rollout)):
            if tag in tags:
                scalars = events.Scalars(tag)
                axis.plot([s.step for s in scalars], [s.value for s in scalars], color=f"C{index}", label=label)
                print(f"{label:<32} {tag:<42} last {scalars[-1].value:.2f}")
    axes[0].set_title("trajectory posterior (predict), held-out episodes")
    axes[1].set_title("rollout source's posterior (training)")
    for axis in axes:
        axis.set_xlabel("environment steps")
        axis.legend(fontsize=8)
    axes[0].set_ylabel("F1 within 5 steps, effective changes")
    figure.suptitle(args.env)
    figure.tight_layout()
    figure.savefig(out / "detection_during_training.png", dpi=120)
    print(f"wrote {out / 'detection_during_training.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=["train", "plot", "detection"])
    parser.add_argument("--algo", default="secbad_ppo", choices=sorted(ALGOS))
    parser.add_argument("--env", default="SeCBAD-CheetahDir-v0")
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--eval-freq", type=int, default=50_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="logs/curves")
    parser.add_argument("--zoo", help="plot: an rl-zoo3 log folder to read the runs of --env from")
    parser.add_argument("--tb", help="detection: the TensorBoard folder of rl-zoo3 runs (train.py -tb)")
    args = parser.parse_args()
    {"train": train, "plot": plot, "detection": detection}[args.command](args)


if __name__ == "__main__":
    main()
