"""Per-step cost of the batched segment-length filter (prints; asserts nothing).

1. Cost of one ``SegmentLengthFilter.step`` for n_envs in {1, 8, 64} and C in {32, 200, 1000}
   candidate slots, exact (``max_segment_length = C``) and pruned (``top_k = C``).
2. Cost per step at t = 100 and at t = 2000 with ``top_k`` fixed and no cap: it must stay flat.
3. The rollout's pattern over a training run (8 envs, ``top_k`` 32, cap 200, 200-step episodes
   restarted with ``reset(mask)``, ``step`` then ``dense_posterior(200)`` as ``BeliefVecEnv`` records
   it): cost per step 10k and 1M env-steps into the run; the ratio must stay near 1 (it was 14x
   before the dense width followed the episode instead of a run-long step counter).

Usage: ``python benchmarks/bench_segment_filter.py [--repeats N] [--device cpu]``
"""

import argparse
import time

import torch

from sb3_secbad.inference import ClippedNormalHazard, SegmentLengthFilter


def time_steps(segment_filter: SegmentLengthFilter, log_likelihood: torch.Tensor, n_steps: int) -> float:
    """Mean seconds per step over ``n_steps`` steps (0 steps: 0)."""
    if n_steps <= 0:
        return 0.0
    if segment_filter.device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for t in range(n_steps):
        segment_filter.step(log_likelihood[t % log_likelihood.shape[0]])
    if segment_filter.device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) / n_steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=200, help="timed steps per configuration")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(0)
    hazard = ClippedNormalHazard(80, 20, 10)

    print(f"torch {torch.__version__}, device {args.device}, 1 thread, float32, hazard {hazard}")
    for title, mode in (("exact (max_segment_length = C)", "max_segment_length"), ("pruned (top_k = C, no cap)", "top_k")):
        print(f"\n1. {title}: per-step cost (microseconds)")
        print(f"{'n_envs':>8} | " + " | ".join(f"C={c:>5}" for c in (32, 200, 1000)))
        for n_envs in (1, 8, 64):
            row = []
            for capacity in (32, 200, 1000):
                log_lik = torch.randn(16, n_envs, capacity + 1, generator=generator).to(args.device)
                segment_filter = SegmentLengthFilter(n_envs, hazard, device=args.device, **{mode: capacity})
                time_steps(segment_filter, log_lik, capacity + 20)  # warm up and fill every slot
                row.append(time_steps(segment_filter, log_lik, args.repeats) * 1e6)
            print(f"{n_envs:>8} | " + " | ".join(f"{us:7.1f}" for us in row))

    print("\n2. top_k = 32, no cap, 8 envs: per-step cost at t = 100 vs t = 2000 (microseconds)")
    log_lik = torch.randn(16, 8, 33, generator=generator).to(args.device)
    segment_filter = SegmentLengthFilter(8, hazard, top_k=32, device=args.device)
    time_steps(segment_filter, log_lik, 100 - args.repeats // 2)
    early = time_steps(segment_filter, log_lik, args.repeats)
    time_steps(segment_filter, log_lik, 2000 - 100 - args.repeats // 2 - args.repeats)
    late = time_steps(segment_filter, log_lik, args.repeats)
    print(f"t ~ 100: {early * 1e6:7.1f}   t ~ 2000: {late * 1e6:7.1f}   ratio late/early: {late / early:.2f}")

    print("\n3. rollout pattern, 8 envs, top_k 32, cap 200: step + dense_posterior(200) per vector step (microseconds)")
    n_envs, episode = 8, 200
    segment_filter = SegmentLengthFilter(n_envs, hazard, max_segment_length=200, top_k=32, device=args.device)
    log_lik = torch.randn(16, n_envs, 33, generator=generator).to(args.device)
    vector_step = 0

    def rollout(n_steps: int) -> float:
        nonlocal vector_step
        start = time.perf_counter()
        for _ in range(n_steps):
            vector_step += 1
            if vector_step % episode == 0:
                segment_filter.reset(torch.ones(n_envs, dtype=torch.bool, device=args.device), pending=False)
            segment_filter.step(log_lik[vector_step % 16])
            segment_filter.dense_posterior(200)
        return (time.perf_counter() - start) / n_steps

    costs = {}
    for env_steps in (10_000, 1_000_000):
        rollout(env_steps // n_envs - args.repeats - vector_step)
        costs[env_steps] = rollout(args.repeats)
    print(
        f"10k env-steps in: {costs[10_000] * 1e6:7.1f}   1M env-steps in: {costs[1_000_000] * 1e6:7.1f}   "
        f"ratio 1M/10k: {costs[1_000_000] / costs[10_000]:.2f}"
    )


if __name__ == "__main__":
    main()
