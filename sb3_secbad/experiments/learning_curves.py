"""Figures of rl-zoo3 training runs (``train.py``): learning curves and detection during training.

Train with ``train.py`` itself (the same code path, settings and log layout as every other run),
evaluating every ``--eval-freq`` steps, then draw:

  python train.py --algo secbad_ppo --env SeCBAD-CheetahDir-v0 -f logs --eval-freq 50000 --eval-episodes 10 -tb logs/tb
  python -m sb3_secbad.experiments.learning_curves plot --zoo logs --env SeCBAD-CheetahDir-v0 --out docs/results/cheetahdir_1M
  python -m sb3_secbad.experiments.learning_curves detection --tb logs/tb --env SeCBAD-CheetahDir-v0 \\
      --out docs/results/cheetahdir_1M

``plot`` draws the evaluations (mean and std over the evaluation episodes) of the latest run of each
algorithm under ``--zoo`` (``FOLDER/<algo>/<env>_<id>/evaluations.npz``, written by SB3's
EvalCallback; SeCBAD-family models evaluate with the trajectory posterior, as at test time).

``detection`` draws, from the TensorBoard logs of such runs (``train.py -tb FOLDER``), the detection
F1 on effective changes during training: the trajectory posterior that ``predict`` uses
(``eval_trajectory_posterior/``, held-out episodes) against the rollout source's
(``rollout_<source>_posterior/``).
"""

import argparse
import pathlib

import numpy as np


def plot(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = pathlib.Path(args.out)
    runs = {}
    for path in pathlib.Path(args.zoo).glob(f"*/{args.env}_*/evaluations.npz"):
        run_id = int(path.parent.name.rsplit("_", 1)[1])
        if run_id >= runs.get(path.parent.parent.name, (0, None))[0]:
            runs[path.parent.parent.name] = (run_id, path)
    paths = [path for _, path in sorted(runs.values(), key=lambda item: item[1].parent.parent.name)]
    if not paths:
        raise SystemExit(f"--zoo: no {args.env}_*/evaluations.npz under {args.zoo} (train with train.py --eval-freq N)")
    root.mkdir(parents=True, exist_ok=True)
    figure, axis = plt.subplots(figsize=(7, 4))
    for path in paths:
        name = path.parent.parent.name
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
    parser.add_argument("command", choices=["plot", "detection"])
    parser.add_argument("--env", default="SeCBAD-CheetahDir-v0")
    parser.add_argument("--out", required=True, help="folder of the figure")
    parser.add_argument("--zoo", default="logs", help="plot: the rl-zoo3 log folder to read the runs of --env from")
    parser.add_argument("--tb", help="detection: the TensorBoard folder of rl-zoo3 runs (train.py -tb)")
    args = parser.parse_args()
    if args.command == "detection" and not args.tb:
        raise SystemExit("detection: give --tb FOLDER (the TensorBoard folder of train.py -tb)")
    {"plot": plot, "detection": detection}[args.command](args)


if __name__ == "__main__":
    main()
