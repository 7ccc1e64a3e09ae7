"""Segment-length posterior on a simulated piecewise-stable context (prints a summary, writes a PNG).

The context follows the authors' segment process: lengths max(int(N(80, 20^2)), 10), a fresh
context U(-3, 3) per segment, per-step noise N(0, 0.3^2). The exact posterior p(G_t | x_1:t) is
computed under the paper's two priors: "prior 1" (constant hazard 1/80) and the exact hazard of the
simulated segment-length distribution.

Usage: ``python examples/segment_posterior_demo.py [--steps 600] [--seed 0] [--out segment_posterior.png]``
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sb3_secbad.inference import ClippedNormalHazard, gaussian_segment_posterior  # noqa: E402


def simulate(n_steps: int, rng: np.random.Generator, noise_std: float):
    """Piecewise-stable context: returns observations x, latent context and true G_t."""
    latent, true_length = [], []
    while len(latent) < n_steps:
        length = max(int(rng.normal(80, 20)), 10)
        latent += [rng.uniform(-3, 3)] * length
        true_length += list(range(1, length + 1))
    latent, true_length = np.array(latent[:n_steps]), np.array(true_length[:n_steps])
    return latent + rng.normal(0, noise_std, n_steps), latent, true_length


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="segment_posterior.png")
    args = parser.parse_args()

    noise_std = 0.3
    x, latent, true_length = simulate(args.steps, np.random.default_rng(args.seed), noise_std)
    priors = {"prior 1: H = 1/80": 1 / 80, "prior 2: exact hazard of max(int(N(80, 20)), 10)": ClippedNormalHazard()}
    # prior on a segment's context: U(-3, 3) has mean 0 and std sqrt(3)
    posteriors = {name: gaussian_segment_posterior(x, h, 0.0, np.sqrt(3.0), noise_std) for name, h in priors.items()}

    figure, axes = plt.subplots(1 + len(posteriors), 1, figsize=(10, 8), sharex=True)
    axes[0].plot(x, ".", ms=2, color="0.6", label="observed context $x_t$")
    axes[0].plot(latent, color="k", lw=1.5, label="latent context $c$")
    axes[0].legend(loc="upper right", fontsize=8)
    changes = np.flatnonzero(true_length == 1)[1:]
    print(f"{args.steps} steps, {len(changes)} change points")
    for axis, (name, posterior) in zip(axes[1:], posteriors.items()):
        top = min(posterior.shape[1], 2 * int(true_length.max()))
        axis.imshow(
            posterior[:, :top].T,
            origin="lower",
            aspect="auto",
            cmap="Blues",
            interpolation="nearest",
            extent=(-0.5, args.steps - 0.5, 0.5, top + 0.5),
            vmin=0,
            vmax=1,
        )
        map_length = posterior.argmax(axis=1) + 1
        axis.plot(true_length, color="k", lw=1, label="true $G_t$")
        axis.plot(map_length, "--", color="tab:red", lw=1, label="MAP $G^*_t$")
        axis.set_ylabel("$G_t$")
        axis.set_title(name, fontsize=9)
        axis.legend(loc="upper left", fontsize=8)
        detected = np.mean([np.any(map_length[c : c + 5] <= 5) for c in changes])
        print(
            f"{name}: accuracy of G*_t {np.mean(map_length == true_length):.3f}, "
            f"changes detected within 5 steps {detected:.2f}"
        )
    axes[-1].set_xlabel("step t")
    figure.tight_layout()
    figure.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
