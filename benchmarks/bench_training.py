"""Training throughput (env-steps/s) of secbad_ppo, varibad_ppo, ppo and recurrent_ppo on
SeCBAD-CheetahDir-v0 with 8 envs, in one run, as ratios to ppo (prints; asserts nothing). Every
algorithm gets the same PPO settings (:data:`PPO_SETTINGS`: n_steps 256, batch 256, 4 epochs).

Goal: secbad_ppo >= 0.5 x ppo, varibad_ppo >= 0.6 x ppo, secbad_ppo >= 4 x recurrent_ppo.

Usage: ``python benchmarks/bench_training.py [--steps 16384] [--env SeCBAD-CheetahDir-v0] [--threads 1]``
"""

import argparse
import time

import torch
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_secbad import ALGOS

#: the PPO settings every algorithm gets (the belief models keep their own defaults)
PPO_SETTINGS = dict(n_steps=256, batch_size=256, n_epochs=4, seed=0)


def make_model(algo: str, env_id: str, n_envs: int):
    if algo in ("secbad_ppo", "varibad_ppo"):
        env = make_vec_env(env_id, n_envs=n_envs, seed=0, wrapper_class=envs.PreviousRewardObservation)
        return ALGOS[algo]("SeCBADPolicy", env, **PPO_SETTINGS)
    env = make_vec_env(env_id, n_envs=n_envs, seed=0)
    policy = "MlpLstmPolicy" if algo == "recurrent_ppo" else "MlpPolicy"
    return ALGOS[algo](policy, env, **PPO_SETTINGS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=16_384, help="timed env steps per algorithm (after one warm-up update)")
    parser.add_argument("--env", default="SeCBAD-CheetahDir-v0")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds per algorithm, interleaved; the best is kept")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.env}, {args.n_envs} envs, n_steps 256")
    algos = ("ppo", "secbad_ppo", "varibad_ppo", "recurrent_ppo")
    models = {algo: make_model(algo, args.env, args.n_envs) for algo in algos}
    rates = {algo: 0.0 for algo in algos}
    for model in models.values():
        model.learn(256 * args.n_envs)  # warm-up: one rollout and update
    for round_index in range(args.rounds):
        for algo, model in models.items():
            steps = args.steps if algo != "recurrent_ppo" else max(args.steps // 4, 256 * args.n_envs)
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rates[algo] = max(rates[algo], steps / (time.perf_counter() - start))
            print(f"round {round_index + 1}: {algo:<15}{steps / (time.perf_counter() - start):>10.0f} env-steps/s", flush=True)
    print()
    for algo in algos:
        print(f"{algo:<15}{rates[algo]:>10.0f} env-steps/s (best of {args.rounds})")
    print(f"\nsecbad_ppo / ppo           = {rates['secbad_ppo'] / rates['ppo']:.2f}  (goal >= 0.5)")
    print(f"secbad_ppo / recurrent_ppo = {rates['secbad_ppo'] / rates['recurrent_ppo']:.1f}  (goal >= 4)")
    print(f"varibad_ppo / ppo          = {rates['varibad_ppo'] / rates['ppo']:.2f}  (goal >= 0.6)")


if __name__ == "__main__":
    main()
