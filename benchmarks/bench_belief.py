"""Speed of the online belief estimator and of the VAE update (prints; asserts nothing).

1. Estimator env-steps/s for 8 envs with Ant-sized spaces (obs 27, action 8, latent 10): dense 200
   candidates, top_k 32 (also with a change head, with its surprise input, with the product-of-factors
   encoder, ``encoder="factors"``, and with a codebook of 256 and 1,024 latents in place of Eq. 6's
   draws), and VariBAD mode,
   against a plain GRU encoder with one hidden state per env (the VariBAD cost), as ratios.
2. One VAE update (segment ELBO forward, backward, Adam step) on 10 episodes of 200 steps with
   50 prefixes x 50 decoded steps, with the GRU and with the factors.

Usage: ``python benchmarks/bench_belief.py [--steps 200] [--threads 1] [--decode-state]``
"""

import argparse
import time

import torch

from sb3_secbad.belief import BeliefVAE, OnlineBeliefEstimator, TrajectoryBatch, segment_elbo
from sb3_secbad.inference import ClippedNormalHazard

N_ENVS, OBS, ACT, LATENT = 8, 27, 8, 10


def time_estimator(estimator: OnlineBeliefEstimator, data, warmup: int) -> float:
    """Seconds per vector step, after ``warmup`` untimed steps."""
    for t, step in enumerate(data):
        if t == warmup:
            start = time.perf_counter()
        estimator.step(*step)
        estimator.belief("map")
    return (time.perf_counter() - start) / (len(data) - warmup)


def time_plain_gru(vae: BeliefVAE, data, warmup: int) -> float:
    """One hidden state per env: embed, GRU step, heads (what a VariBAD encoder costs)."""
    cell = torch.nn.GRUCell(vae.gru.input_size, vae.gru.hidden_size)
    hidden = vae.initial_hidden(N_ENVS)
    with torch.no_grad():
        for t, (_, action, reward, obs, _) in enumerate(data):
            if t == warmup:
                start = time.perf_counter()
            hidden = cell(vae.embed(obs, action, reward), hidden)
            vae.mean_head(hidden), vae.logvar_head(hidden)
    return (time.perf_counter() - start) / (len(data) - warmup)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="timed vector steps per configuration")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--decode-state", action="store_true", help="also score with the transition decoder")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    vae = BeliefVAE(OBS, ACT, context_dim=1, latent_dim=LATENT, decode_state=args.decode_state)
    with_head = {
        surprise: BeliefVAE(
            OBS,
            ACT,
            context_dim=1,
            latent_dim=LATENT,
            decode_state=args.decode_state,
            change_head=True,
            change_surprise=surprise,
        )
        for surprise in (False, True)
    }
    factors = BeliefVAE(OBS, ACT, context_dim=1, latent_dim=LATENT, decode_state=args.decode_state, encoder="factors")
    warmup = 210  # fill all 200 slots before timing
    n_steps = warmup + args.steps
    obs = torch.randn(n_steps + 1, N_ENVS, OBS)
    data = [
        (obs[t], torch.randn(N_ENVS, ACT), torch.randn(N_ENVS), obs[t + 1], torch.full((N_ENVS,), t == 0))
        for t in range(n_steps)
    ]
    hazard = ClippedNormalHazard(80, 20, 10)
    decoders = "reward + state" if args.decode_state else "reward"
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), 8 envs, obs {OBS}, act {ACT}, latent {LATENT}, "
        f"decoders: {decoders}"
    )
    baseline = time_plain_gru(vae, data, warmup)
    print(f"\n{'estimator':<44}{'ms/step':>9}{'env-steps/s':>13}{'x plain GRU':>13}")
    print(f"{'plain GRU encoder, one state per env':<44}{baseline * 1e3:>9.3f}{N_ENVS / baseline:>13.0f}{1.0:>13.1f}")
    top_k = dict(max_segment_length=200, top_k=32, n_samples=4)
    configurations = [
        ("SeCBAD dense, 200 candidates, 4 samples", vae, dict(max_segment_length=200, n_samples=4)),
        ("SeCBAD top_k 32 (cap 200), 4 samples", vae, top_k),
        ("  + change head", with_head[False], top_k),
        ("  + change head with its surprise input", with_head[True], top_k),
        ("  with encoder='factors' (rank 2)", factors, top_k),
        ("SeCBAD top_k 32 (cap 200), 16 samples", vae, dict(max_segment_length=200, top_k=32, n_samples=16)),
        ("  with a codebook of 256 latents", vae, dict(top_k, codebook=torch.randn(256, LATENT))),
        ("  with a codebook of 1,024 latents", vae, dict(top_k, codebook=torch.randn(1024, LATENT))),
        ("VariBAD mode (segment_source='episode')", vae, dict(segment_source="episode")),
    ]
    for name, model, kwargs in configurations:
        seconds = time_estimator(OnlineBeliefEstimator(model, N_ENVS, hazard, **kwargs), data, warmup)
        print(f"{name:<44}{seconds * 1e3:>9.3f}{N_ENVS / seconds:>13.0f}{seconds / baseline:>13.1f}")

    episodes, length = 10, 200
    batch = TrajectoryBatch(
        torch.randn(episodes, length, OBS),
        torch.randn(episodes, length, ACT),
        torch.randn(episodes, length),
        torch.randn(episodes, length, 1),
        torch.full((episodes,), length),
    )
    starts = torch.rand(episodes, length) < 1 / 80
    print()
    for name, model in (("GRU", vae), ("factors", factors)):
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        durations = []
        for _ in range(6):
            start = time.perf_counter()
            loss = segment_elbo(model, batch, starts, n_elbo=50, n_decode=50)["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            durations.append(time.perf_counter() - start)
        print(f"VAE update ({name}), 10 episodes x 200 steps, 50 prefixes x 50 decoded: {min(durations[1:]) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
