"""The paper's motivating example (Figure 3): exact beliefs over the hidden goal of SeCBAD-GridWorld-v0.

The agent walks a fixed path that sweeps the 4 x 5 grid; the goal moves between segments. Along the
path we compute, exactly,

- the "vanilla" belief, which assumes one goal for the whole episode (``episode_belief``),
- SeCBAD's belief, the mixture over segment lengths of Eq. 8 (``categorical_segment_posterior``),
- G*_t, the most probable current segment length,

and plot them against the true goal. Prints the mean belief mass on the true goal for both.

Usage: ``python examples/gridworld_belief_figure.py [--seed 0] [--steps 300] [--out gridworld_belief.png]``
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from envs.gridworld import walk_fixed_path  # noqa: E402
from sb3_secbad.inference import categorical_segment_posterior, episode_belief, hazard_from_spec  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", default="gridworld_belief.png")
    args = parser.parse_args()

    env, goals, log_likelihood, true_length = walk_fixed_path(args.seed, args.steps)
    vanilla = episode_belief(log_likelihood)
    segment_posterior, secbad = categorical_segment_posterior(log_likelihood, hazard_from_spec(env.segment_spec))
    map_length = segment_posterior.argmax(axis=1) + 1
    steps = np.arange(args.steps)
    truth = np.zeros_like(vanilla)
    truth[steps, goals] = 1.0

    figure, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for axis, table, title in zip(
        axes[:3],
        (truth, vanilla, secbad),
        ("true goal $s^*$", "vanilla belief (one goal per episode)", "SeCBAD belief (Eq. 8)"),
    ):
        axis.imshow(table.T, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=1, interpolation="nearest")
        axis.set_ylabel("goal cell")
        axis.set_title(title, fontsize=9)
    axes[3].plot(true_length, color="k", lw=1, label="true $G_t$")
    axes[3].plot(map_length, "--", color="tab:red", lw=1, label="SeCBAD $G^*_t$")
    axes[3].set_ylabel("$G_t$")
    axes[3].set_xlabel("step t")
    axes[3].legend(loc="upper left", fontsize=8)
    figure.tight_layout()
    figure.savefig(args.out, dpi=120)
    print(
        f"mean belief on the true goal: vanilla {vanilla[steps, goals].mean():.3f}, SeCBAD {secbad[steps, goals].mean():.3f}"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
