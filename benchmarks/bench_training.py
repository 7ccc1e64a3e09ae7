"""Training throughput (env-steps/s) of secbad_ppo, varibad_ppo, ppo and recurrent_ppo on
SeCBAD-CheetahDir-v0 at 8, 16 and 32 envs (``--n-envs``), in one run, as ratios to ppo at each count
(prints; asserts nothing). Every algorithm gets the same PPO settings (:data:`PPO_SETTINGS`: n_steps
256, batch 256, 4 epochs) at every count; the fixed cost per vector step is shared by more envs as
the count grows.

Goal: secbad_ppo >= 0.5 x ppo, varibad_ppo >= 0.6 x ppo, secbad_ppo >= 4 x recurrent_ppo.

Usage: ``python benchmarks/bench_training.py [--steps 16384] [--n-envs 8 16 32] [--env SeCBAD-CheetahDir-v0] [--threads 1]
[--device auto]`` (``--device cuda``: the networks, the estimator and the VAE on the GPU, the envs on
the CPU; every number below is the CPU's, as no GPU has been available to the project)

Where the time goes: a cProfile of 16,384 steps of ``secbad_ppo`` and of ``ppo`` (``--threads 1``,
2026-12-15, beside two training runs; the profiler and the shared cores make the totals 9.8 s and
3.9 s for what takes 7.9 s and 2.7 s alone unprofiled, and the profiler inflates the many small
calls most):

====================================================  ==========  =====
part (profiled seconds)                               secbad_ppo  ppo
====================================================  ==========  =====
MuJoCo envs and DummyVecEnv (with its info copies)     2.21        2.03
policy forward in the rollouts                         0.96        0.82
PPO update                                             1.11        0.71
VAE update (1 per rollout, 10 episodes)                0.81        -
estimator step: GRU over 8 x 33 candidates             0.77        -
estimator step: filter 0.54, context model 0.29,       1.41        -
embedding and the rest 0.58
belief read 0.49, belief normaliser 0.29               0.78        -
rest of the wrapper (recording, policy                 1.39        -
observation, info parsing, checks)
rest of the rollout loop                               0.37        0.35
====================================================  ==========  =====

Unprofiled, ``varibad_ppo`` (one candidate) costs 3.9 s per 16,384 steps more than ``ppo``, already
above the 2.7 s that 0.5 x would leave ``secbad_ppo``: the goal needs the fixed per-step work cut
(about 60 small torch ops and numpy round trips, each costing 3-10 us of dispatch on this CPU), not
fewer candidates. Fusing them with ``torch.compile`` pays less than that needs: the filter step alone
compiled takes 49 us against 80 us eager, and a prototype of the whole rollout step of the context
source in one branch-free graph (context model, filter, GRU, belief draw, normaliser) 0.69 ms
against 1.28 ms for today's code (both beside two training runs; the GRU's 0.4 ms of matrix
products stay), about 1.2 s of the 7.9 s: 0.34 x would become about 0.39 x.

The script also prints each algorithm's split into rollouts, VAE update and PPO update, and what
the goals leave to the rollout side. One run (2026-12-16, ``--threads 1 --rounds 1``, beside two
training runs; ppo 6058, secbad_ppo 1908 (0.31 x), varibad_ppo 2366 (0.39 x) env-steps/s), seconds
per 16,384 steps:

=============  ========  ==========  ==========
algorithm      rollouts  VAE update  PPO update
=============  ========  ==========  ==========
ppo            2.04      -           0.66
secbad_ppo     6.63      0.88        1.07
varibad_ppo    4.96      0.82        1.14
=============  ========  ==========  ==========

The VAE update and the larger policy update (the belief embedding) alone cap both belief models at
0.68 x; within that, the goals leave the rollout side 86 us (secbad_ppo) and 31 us (varibad_ppo) per
env step beyond ppo's, against 280 us and 178 us today: the rollout overhead must shrink 3.3 x and
5.7 x, where the GRU over the 33 candidates alone takes about 50 us per env step and one batched GRU
call of VariBAD's 8 envs 12-20 us (``bench_belief.py``).

Fewer candidates (a smaller ``top_k``) would cut the GRU and the filter, but not for free: over
16,384 rollout steps of a trained CheetahDir model (the prior grid's ``empirical`` seed 1,
2026-12-16), the posterior mass outside the k most probable of the 32 slots was, mean / 99th
percentile, for the ``context`` source (training) k=8 0.066 / 0.68, k=16 0.037 / 0.39, k=24 0.012 /
0.13, and for the ``trajectory`` source k=8 0.12 / 0.23, k=16 0.070 / 0.15: after a stretch without a
visible change the posterior spreads over every length since the last one, so a shorter list drops
real mass (and would need the detection grid again).
"""

import argparse
import time
from collections import defaultdict
from typing import Dict

import torch
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_secbad import ALGOS

#: the PPO settings every algorithm gets (the belief models keep their own defaults)
PPO_SETTINGS = dict(n_steps=256, batch_size=256, n_epochs=4, seed=0)


def make_model(algo: str, env_id: str, n_envs: int, device: str = "auto"):
    """One algorithm with :data:`PPO_SETTINGS` on ``n_envs`` envs of ``env_id``, on torch ``device``."""
    if algo in ("secbad_ppo", "varibad_ppo"):
        env = make_vec_env(env_id, n_envs=n_envs, seed=0, wrapper_class=envs.PreviousRewardObservation)
        return ALGOS[algo]("SeCBADPolicy", env, device=device, **PPO_SETTINGS)
    env = make_vec_env(env_id, n_envs=n_envs, seed=0)
    policy = "MlpLstmPolicy" if algo == "recurrent_ppo" else "MlpPolicy"
    return ALGOS[algo](policy, env, device=device, **PPO_SETTINGS)


def time_parts(model, seconds: Dict[str, float]) -> None:
    """Accumulate the wall time of the model's rollouts, VAE update (the belief models) and whole
    update into ``seconds`` (keys ``rollouts``, ``vae``, ``update``), by wrapping its bound methods."""
    for name, key in (("collect_rollouts", "rollouts"), ("train_vae", "vae"), ("train", "update")):
        method = getattr(model, name, None)
        if method is None:
            continue

        def timed(*args, _method=method, _key=key, **kwargs):
            start = time.perf_counter()
            try:
                return _method(*args, **kwargs)
            finally:
                seconds[_key] += time.perf_counter() - start

        setattr(model, name, timed)


def measure(args, n_envs: int) -> Dict[str, float]:
    """Every algorithm's best rate at ``n_envs`` envs (the same PPO settings), with its printed split;
    returns env-steps/s by algorithm."""
    algos = ("ppo", "secbad_ppo", "varibad_ppo", "recurrent_ppo")
    models = {algo: make_model(algo, args.env, n_envs, args.device) for algo in algos}
    device = models["secbad_ppo"].device
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {device}, {args.env}, {n_envs} envs, n_steps 256")
    rates = {algo: 0.0 for algo in algos}
    #: per algorithm, the seconds per timed step of each part in its fastest round
    parts: Dict[str, Dict[str, float]] = {}
    for model in models.values():
        model.learn(256 * n_envs)  # warm-up: one rollout and update
    for round_index in range(args.rounds):
        for algo, model in models.items():
            # whole rollouts: at least two per timed round, however many envs
            steps = max(args.steps if algo != "recurrent_ppo" else args.steps // 4, 2 * 256 * n_envs)
            seconds: Dict[str, float] = defaultdict(float)
            time_parts(model, seconds)
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rate = steps / (time.perf_counter() - start)
            if rate > rates[algo]:
                rates[algo] = rate
                parts[algo] = {key: value / steps for key, value in seconds.items()}
            for name in ("collect_rollouts", "train_vae", "train"):
                model.__dict__.pop(name, None)  # the class's own methods again
            print(f"round {round_index + 1}: {algo:<15}{rate:>10.0f} env-steps/s", flush=True)
    for model in models.values():
        model.env.close()
    print()
    for algo in algos:
        print(f"{algo:<15}{rates[algo]:>10.0f} env-steps/s (best of {args.rounds})")
    print(f"\nsecbad_ppo / ppo           = {rates['secbad_ppo'] / rates['ppo']:.2f}  (goal >= 0.5)")
    print(f"secbad_ppo / recurrent_ppo = {rates['secbad_ppo'] / rates['recurrent_ppo']:.1f}  (goal >= 4)")
    print(f"varibad_ppo / ppo          = {rates['varibad_ppo'] / rates['ppo']:.2f}  (goal >= 0.6)")
    per = args.steps
    print(f"\nseconds per {per} env steps (fastest round): rollouts, VAE update, PPO update")
    for algo in algos:
        part = parts[algo]
        ppo_update = part.get("update", 0.0) - part.get("vae", 0.0)
        print(f"{algo:<15}{per * part['rollouts']:>8.2f}{per * part.get('vae', 0.0):>8.2f}{per * ppo_update:>8.2f}")
    ppo_total = sum(per * parts["ppo"].get(key, 0.0) for key in ("rollouts", "update"))
    for algo, goal in (("secbad_ppo", 0.5), ("varibad_ppo", 0.6)):
        # the ratio this algorithm would reach if its rollouts cost no more than ppo's: the ceiling
        # that its VAE update and its larger policy update leave, whatever the rollout side does;
        # and the rollout time beyond ppo's that the goal leaves, against today's
        fixed = per * (parts[algo].get("update", 0.0) - parts["ppo"].get("update", 0.0))
        allowed = ppo_total / goal - ppo_total - fixed
        now = per * (parts[algo]["rollouts"] - parts["ppo"]["rollouts"])
        print(
            f"{algo}: / ppo with rollouts as cheap as ppo's = {ppo_total / (ppo_total + fixed):.2f}; "
            f"rollout time beyond ppo's per env step: {1e6 * now / per:.0f} us, the goal {goal} leaves "
            f"{1e6 * max(allowed, 0.0) / per:.0f} us"
        )
    print()
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=16_384, help="timed env steps per algorithm (after one warm-up update)")
    parser.add_argument("--env", default="SeCBAD-CheetahDir-v0")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[8, 16, 32], help="env counts, each measured alike")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds per algorithm, interleaved; the best is kept")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    parser.add_argument("--device", default="auto", help="torch device of every model (SB3's 'auto': CUDA where present)")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    table = {n_envs: measure(args, n_envs) for n_envs in args.n_envs}
    print("env-steps/s and ratios to ppo by env count (the same PPO settings at each):")
    print(f"{'n_envs':>6} {'ppo':>8} {'secbad_ppo':>11} {'varibad_ppo':>12} {'recurrent_ppo':>14}  secbad/ppo  varibad/ppo")
    for n_envs, rates in table.items():
        print(
            f"{n_envs:>6} {rates['ppo']:>8.0f} {rates['secbad_ppo']:>11.0f} {rates['varibad_ppo']:>12.0f} "
            f"{rates['recurrent_ppo']:>14.0f}  {rates['secbad_ppo'] / rates['ppo']:>10.2f}  "
            f"{rates['varibad_ppo'] / rates['ppo']:>11.2f}"
        )


if __name__ == "__main__":
    main()
