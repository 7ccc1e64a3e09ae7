"""How much posterior mass a shorter candidate list would drop: over the rollout steps of a saved
``secbad_ppo`` model, the mass of p(G_t | .) outside the ``k`` most probable slots of the estimator
(its ``top_k`` slots), for several ``k`` (prints; asserts nothing).

The rollouts run through the training code path (``learn`` with a zero learning rate and no VAE
update, so the model does not change), with the chosen segment source driving the posterior:
``context`` (what training uses) or ``trajectory`` (what ``predict`` uses). A ``k`` whose mass
outside stays small at every step would make a cheaper candidate set at no cost in accuracy; the
numbers of 2026-12-16 are in ``bench_training.py``'s docstring and ``docs/benchmarks.md``.

Usage: ``python benchmarks/bench_candidate_mass.py MODEL.zip [--env SeCBAD-CheetahDir-v0]
[--source context] [--steps 8192]``
"""

import argparse
from typing import Dict, List

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_secbad import ALGOS

#: the list lengths compared (each at most the model's ``top_k``)
LENGTHS = (1, 2, 4, 8, 12, 16, 24)


class CandidateMassCallback(BaseCallback):
    """After every rollout step, the mass outside the ``k`` most probable slots of each env.

    :param lengths: the ``k`` to measure
    """

    def __init__(self, lengths=LENGTHS):
        super().__init__()
        self.lengths = lengths
        self.outside: Dict[int, List[np.ndarray]] = {k: [] for k in lengths}

    def _on_step(self) -> bool:
        posterior = self.model.env.estimator.filter.posterior
        kept = torch.sort(posterior, dim=1, descending=True).values.cumsum(dim=1)
        for k in self.lengths:
            if k <= kept.shape[1]:
                self.outside[k].append((1.0 - kept[:, k - 1]).clamp(min=0.0).numpy())
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a saved secbad_ppo model (.zip)")
    parser.add_argument("--env", default="SeCBAD-CheetahDir-v0")
    parser.add_argument("--source", default="context", choices=["context", "trajectory"], help="segment source")
    parser.add_argument("--steps", type=int, default=8 * 256 * 4, help="env steps (over 8 envs)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the envs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = make_vec_env(args.env, n_envs=8, seed=args.seed, wrapper_class=envs.PreviousRewardObservation)
    model = ALGOS["secbad_ppo"].load(
        args.model, env=env, device="cpu", segment_source=args.source, learning_rate=0.0, vae_updates=0, verbose=0
    )
    callback = CandidateMassCallback()
    model.learn(args.steps, callback=callback)
    print(f"{args.env}, {args.source} source, top_k {model.top_k}, {args.steps} env steps")
    print(f"{'k':>4} {'mean':>10} {'p99':>10} {'max':>10}   (posterior mass outside the k most probable slots)")
    for k, values in callback.outside.items():
        if values:
            mass = np.concatenate(values)
            print(f"{k:>4} {mass.mean():>10.3g} {np.quantile(mass, 0.99):>10.3g} {mass.max():>10.3g}")


if __name__ == "__main__":
    main()
