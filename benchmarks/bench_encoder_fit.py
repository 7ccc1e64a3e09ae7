"""Fresh belief models fit offline to one policy's transitions: which architecture holds the context
(prints; asserts nothing).

    python benchmarks/bench_encoder_fit.py --model secbad_ppo:logs/.../SeCBAD-AntDir-v0.zip \\
        --env SeCBAD-AntDir-v0 --variant paper="{}" --variant joint="dict(embedding_layers=(128,))"

A saved SeCBAD-family model runs seeded episodes (stochastic actions, for varied transitions) in the
env its run was trained on; the episodes are split into a training and a held-out set. For every
``--variant`` (``BeliefVAE`` arguments on top of the model's own) and every ``--fit-seeds`` seed, a
fresh belief model is fit with the segment ELBO under the **true** segmentation (the ``context``
source's training without its detection step: the same loss, learning rate, batch and draws as
``SeCBADPPO``'s defaults) for ``--updates`` Adam steps, then scored on the held-out episodes:

- ``belief``: the RMS of the reward decoder's mean under the true segment's belief (one step ahead:
  the belief holds the segment's transitions before the predicted one), over the steps with at
  least ``--settled`` earlier steps of their segment;
- ``best``: the same decoder at one latent per held-out segment fit to the segment's own rewards
  (a perfect encoder for that decoder);
- ``floor``: the env's own reward noise given the true context on those steps (Monte Carlo of
  ``reward_given_context``), where the env declares its reward function;
- ``context error`` (with ``--context-probe``): how precisely the beliefs hold the context. A
  probe MLP (128, 128) maps the belief mean to the segment's context (the mean of its observed
  ``x_t``, within ``noise_std / sqrt(length)`` of the latent one), fit on the training episodes'
  beliefs; its error on the held-out ones by how far into its segment a step is (1-5, 6-20, 21+
  transitions): RMS and median absolute error, for ``--context-probe angle`` of the direction
  (the probe reads ``(cos, sin)``; radians), for ``value`` of the context itself. Beside it, where
  the env declares its reward likelihood, the same error of the exact posterior's mean given the
  true segment's rewards so far (``exact``: privileged, the ceiling of any encoder on these steps).

- ``calibration`` (with ``--calibration``): whether the beliefs are as wide as their error. On the
  held-out transitions, the mean negative log-likelihood of the reward under Eq. 6's predictive
  (the decoder averaged over 64 draws from the true segment's belief), with the belief's variance
  scaled by 0.25, 1, 4 and 16, per bin of transitions into the segment: a belief that is too narrow
  scores better when widened (an NLL that falls from x1 to x4), a calibrated one is best at x1.
  ``--kl-weight`` sets the fits' KL weight (the ELBO's, 0.1 by default as in ``SeCBADPPO``; a
  weight below 1 rewards beliefs narrower than the posterior of the decoder's likelihood), and
  ``--decode`` what each prefix's belief reconstructs: ``segment``, the whole segment (the
  default, VariBAD's: a belief asked to predict steps it has not seen), ``past``, the segment up to
  the prefix, or ``current``, the prefix's own step (with the KL to the previous step's belief at
  weight 1, a Bayesian filter's update, ``q_t ~ q_{t-1} p(e_t | c)``).

The model's own trained belief model is scored the same way on the same episodes (``trained
model``). ``belief`` far above ``best`` is the encoder's loss of the context; ``best`` far above ``floor``
the decoder's. The policy never acts on these models: one fixed data set, so the variants differ by
architecture alone, at a fraction of a training run's cost.
"""

import argparse
import ast
import json
import pathlib
from typing import Dict, Iterator, List, Tuple

import numpy as np
import torch
from bench_belief_information import fit_segment_latents  # noqa: E402  (a script beside this one)

from sb3_secbad.belief import BeliefVAE, TrajectoryBatch, encode_segments, segment_elbo
from sb3_secbad.cli import evaluate
from sb3_secbad.ppo.buffers import EpisodeBuffer, EpisodeRecord
from sb3_secbad.ppo.guidance import reset_infos
from sb3_secbad.ppo.policies import OBSERVATION_KEY, PREVIOUS_REWARD_KEY
from sb3_secbad.provenance import code_commit


@torch.no_grad()
def collect(model, env, n_episodes: int, seed: int, floor_draws: int = 64) -> List[Dict[str, np.ndarray]]:
    """Seeded episodes as the VAE buffer stores them (row ``k`` holds step ``k + 1``), with the latent
    context and, where the env declares its reward function, the reward noise std given it."""
    base = env.unwrapped.envs[0].unwrapped
    reward_at = getattr(base, "reward_given_context", None)
    grid = base.context_grid() if getattr(base, "declares_reward_likelihood", False) else None
    rng = np.random.default_rng([seed, 2])
    episodes = []
    for episode in range(n_episodes):
        env.seed(seed + episode)
        obs = env.reset()
        first_info = reset_infos(env)[0]
        keys = ("obs", "actions", "rewards", "contexts", "segment_start", "floor", "log_likelihood")
        rows = {key: [] for key in keys}
        rows["obs"].append(np.asarray(obs[OBSERVATION_KEY][0], np.float32))
        rows["contexts"].append(np.asarray(first_info.get("context", np.zeros(0)), np.float32))
        rows["segment_start"].append(True)
        state, start = None, True
        while True:
            action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=False)
            obs, _, dones, infos = env.step(action)
            start = False
            rows["actions"].append(model.policy.action_features(action)[0].cpu().numpy())
            rows["rewards"].append(float(np.asarray(obs[PREVIOUS_REWARD_KEY]).reshape(-1)[0]))
            info = infos[0]
            floor = np.nan
            if reward_at is not None:
                latent = np.asarray(info["latent_context"], dtype=np.float64)
                draws = latent + base.process.noise_std * rng.standard_normal((floor_draws, latent.size))
                floor = float(np.std([reward_at(info, x) for x in draws]))
            rows["floor"].append(floor)
            if grid is not None:  # the exact reward likelihood on the context grid (privileged)
                rows["log_likelihood"].append(base.reward_log_likelihood(rows["rewards"][-1], info, grid[0]))
            if dones[0]:  # the next observation is already the next episode's
                break
            rows["obs"].append(np.asarray(obs[OBSERVATION_KEY][0], np.float32))
            rows["contexts"].append(np.asarray(info.get("context", np.zeros(0)), np.float32))
            rows["segment_start"].append(bool(info["segment_start"]))
        steps = len(rows["obs"])
        episodes.append(
            {
                "obs": np.stack(rows["obs"]),
                "actions": np.stack(rows["actions"][: steps - 1] + [np.zeros_like(rows["actions"][0])]),
                "rewards": np.array(rows["rewards"][: steps - 1] + [0.0], np.float32),
                "contexts": np.stack(rows["contexts"]),
                "segment_start": np.array(rows["segment_start"]),
                "floor": np.array(rows["floor"][: steps - 1] + [np.nan]),
            }
        )
        if grid is not None:
            log_likelihood = np.stack(rows["log_likelihood"][: steps - 1])
            episodes[-1]["log_likelihood"] = np.concatenate([log_likelihood, np.zeros_like(log_likelihood[:1])])
            episodes[-1]["grid"] = grid
    return episodes


def records(episodes: List[Dict[str, np.ndarray]]) -> List[EpisodeRecord]:
    """The collected episodes as the VAE buffer's records."""
    fields = ("obs", "actions", "rewards", "contexts", "segment_start")
    return [EpisodeRecord(*(episode[key] for key in fields)) for episode in episodes]


#: what each prefix's belief decodes (``--decode``): its whole segment, the segment up to the
#: prefix, or the prefix's own step; as ``segment_elbo``'s ``decode_future`` and ``decode_current``
DECODE_TARGETS = {"segment": {}, "past": {"decode_future": False}, "current": {"decode_current": True}}


def fit(
    vae: BeliefVAE, episodes, updates: int, batch_size: int, seed: int, kl_weight: float = 0.1, decode: str = "segment"
) -> BeliefVAE:
    """``updates`` Adam steps (lr 1e-3) on the segment ELBO (``kl_weight``, the ``decode`` targets of
    :data:`DECODE_TARGETS`) under the true segmentation."""
    buffer = EpisodeBuffer(len(episodes))
    for record in records(episodes):
        buffer.add(record)
    optimizer = torch.optim.Adam(vae.parameters(), lr=1e-3)
    rng, generator = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    for _ in range(updates):
        batch, segment_start, _ = buffer.sample(batch_size, rng, torch.device("cpu"))
        loss = segment_elbo(vae, batch, segment_start, kl_weight=kl_weight, generator=generator, **DECODE_TARGETS[decode])[
            "loss"
        ]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return vae


def next_transitions(batch: TrajectoryBatch, segment_start: torch.Tensor):
    """The transitions arriving at rows 1, 2, ... of ``batch``'s episodes, each to be predicted from
    the belief after the row before: the ``(B, T - 1)`` mask ``valid`` of rows inside their episode
    and, over its rows, ``continues`` (the row is not a segment start, so the belief before it is
    of the same segment), ``(s_{t-1}, a_{t-1}, s_t)`` and ``r_{t-1}``."""
    valid = torch.arange(1, batch.rewards.shape[1]).unsqueeze(0) < batch.episode_length.unsqueeze(1)
    step = (batch.obs[:, :-1][valid], batch.actions[:, :-1][valid], batch.obs[:, 1:][valid])
    return valid, (~segment_start[:, 1:])[valid], step, batch.rewards[:, :-1][valid]


def score(vae: BeliefVAE, batch: TrajectoryBatch, segment_start: torch.Tensor, floor: torch.Tensor, settled: int):
    """``belief``, ``best`` and ``floor`` RMS on the settled steps of ``batch`` (module docstring)."""
    with torch.no_grad():
        mean, _, count = encode_segments(vae, batch, segment_start)
    valid, continues, step, target = next_transitions(batch, segment_start)
    keep = continues & (count[:, :-1][valid] >= settled)
    with torch.no_grad():
        predicted = vae.reward_distribution(*step, mean[:, :-1][valid]).mean.reshape(-1)
    segment = torch.cumsum(segment_start.long().flatten(), 0).reshape(segment_start.shape)[:, 1:][valid]
    best = fit_segment_latents(vae, step, target, segment, torch.arange(target.shape[0]), 300)

    def rms(values: torch.Tensor) -> float:
        return float(values[keep].pow(2).mean().sqrt())

    result = {"n_scored": int(keep.sum()), "belief": rms(predicted - target), "best": rms(best - target)}
    kept_floor = floor[:, :-1][valid][keep]
    result["floor"] = float(kept_floor.pow(2).mean().sqrt()) if torch.isfinite(kept_floor).all() else None
    return result


#: the probe's bins of transitions into the segment
PROBE_BINS = ((1, 5), (6, 20), (21, None))
#: factors on the belief's variance at which the predictive is scored (``calibration``)
VARIANCE_SCALES = (0.25, 1.0, 4.0, 16.0)


def predictive_nll(
    vae: BeliefVAE, batch: TrajectoryBatch, segment_start: torch.Tensor, n_draws: int = 64
) -> Dict[str, Dict[str, float]]:
    """The ``calibration`` of the module docstring: per :data:`VARIANCE_SCALES` factor ``s``, the
    mean negative log of Eq. 6's reward predictive, ``mean_k p(r | c_k)`` with ``c_k`` drawn from
    ``N(mean, s * var)`` of the true segment's belief before the transition, per :data:`PROBE_BINS`
    bin of the belief's transitions. The same standard-normal draws at every scale."""
    with torch.no_grad():
        mean, logvar, count = encode_segments(vae, batch, segment_start)
        valid, continues, (prev_obs, action, obs), reward = next_transitions(batch, segment_start)
        belief_count = count[:, :-1][valid]
        keep = continues & (belief_count > 0)
        prev_obs, action, obs, reward, belief_count = (x[keep] for x in (prev_obs, action, obs, reward, belief_count))
        belief_mean, belief_std = mean[:, :-1][valid][keep], torch.exp(0.5 * logvar[:, :-1][valid][keep])
        noise = torch.randn((1, n_draws, vae.latent_dim), generator=torch.Generator().manual_seed(0))
        result = {}
        for scale in VARIANCE_SCALES:
            latent = belief_mean.unsqueeze(1) + (scale**0.5) * belief_std.unsqueeze(1) * noise
            log_likelihood = vae.reward_log_likelihood(prev_obs, action, reward, obs, latent)
            nll = -(torch.logsumexp(log_likelihood, dim=-1) - np.log(n_draws))
            result[f"{scale:g}"] = {name: float(nll[rows].mean()) for name, rows in probe_bin_rows(belief_count)}
    return result


def segment_context(batch: TrajectoryBatch, segment_start: torch.Tensor) -> torch.Tensor:
    """``(B, T)`` the mean of the observed context (first dimension) over each row's true segment."""
    segment = torch.cumsum(segment_start.long().flatten(), 0) - 1
    valid = (torch.arange(segment_start.shape[1]).unsqueeze(0) < batch.episode_length.unsqueeze(1)).flatten()
    values = batch.contexts[..., 0].flatten()
    total = torch.zeros(int(segment.max()) + 1).index_add_(0, segment[valid], values[valid])
    count = torch.bincount(segment[valid], minlength=total.shape[0]).clamp(min=1)
    return (total / count)[segment].reshape(segment_start.shape)


def probe_bin_rows(count: torch.Tensor) -> Iterator[Tuple[str, torch.Tensor]]:
    """The name (``"1-5"``, ..., ``"21+"``) and row mask of each :data:`PROBE_BINS` bin of ``count``."""
    for low, high in PROBE_BINS:
        rows = (count >= low) & (count <= (high if high is not None else count.max()))
        yield (f"{low}-{high}" if high is not None else f"{low}+"), rows


def binned(error: torch.Tensor, count: torch.Tensor) -> Dict[str, Dict[str, float]]:
    """RMS, median absolute error and size of ``error`` per :data:`PROBE_BINS` bin of ``count``."""
    result = {}
    for name, rows in probe_bin_rows(count):
        selected = error[rows]
        rms, median = float(selected.pow(2).mean().sqrt()), float(selected.abs().median())
        result[name] = {"rms": rms, "median": median, "n": int(rows.sum())}
    return result


def context_error(predicted: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """The error of predicted contexts: the wrapped angle between ``(cos, sin)`` pairs for
    ``"angle"``, the difference for ``"value"``."""
    if kind != "angle":
        return (predicted - target).squeeze(-1)
    error = torch.atan2(predicted[..., 1], predicted[..., 0]) - torch.atan2(target[..., 1], target[..., 0])
    return torch.atan2(torch.sin(error), torch.cos(error))


def context_target(context: torch.Tensor, kind: str) -> torch.Tensor:
    """``(cos, sin)`` of an angle for ``"angle"``, the value as a column for ``"value"``."""
    return torch.stack([torch.cos(context), torch.sin(context)], -1) if kind == "angle" else context.unsqueeze(-1)


def exact_posterior_means(episodes: List[Dict[str, np.ndarray]], steps: int, kind: str) -> torch.Tensor:
    """``(B, T, 2 or 1)``: at every row, the mean of ``(cos c, sin c)`` (or of ``c``) under the exact
    posterior over the context grid given the true segment's rewards so far (the env's reward
    likelihood, privileged: the ceiling of any encoder on these transitions)."""
    means = []
    for episode in episodes:
        grid, log_prior = episode["grid"]
        features = context_target(torch.as_tensor(grid[:, 0]), kind).numpy()  # (K, f)
        into_row = np.concatenate([np.zeros_like(episode["log_likelihood"][:1]), episode["log_likelihood"][:-1]])
        total = np.cumsum(into_row, axis=0)
        rows = np.arange(len(into_row))
        begin = np.maximum.accumulate(np.where(episode["segment_start"], rows, 0))
        before = np.where(begin[:, None] > 0, total[np.maximum(begin - 1, 0)], 0.0)
        log_posterior = log_prior + total - before
        weight = np.exp(log_posterior - log_posterior.max(axis=1, keepdims=True))
        mean = (weight @ features) / weight.sum(axis=1, keepdims=True)
        means.append(np.pad(mean, [(0, steps - len(mean)), (0, 0)]))
    return torch.as_tensor(np.stack(means), dtype=torch.float32)


def context_probe(vae: BeliefVAE, training, held_out, kind: str, exact=None, steps: int = 5000) -> Dict[str, Dict]:
    """The ``context error`` of the module docstring: ``training`` and ``held_out`` are
    ``(batch, segment_start)`` pairs; returns per bin ``rms``, ``median`` and ``n`` (under
    ``"probe"``; under ``"exact"`` the same for ``exact``, the held-out rows' exact posterior means
    of :func:`exact_posterior_means`, where given)."""

    def beliefs(batch, segment_start):
        with torch.no_grad():
            mean, _, count = encode_segments(vae, batch, segment_start)
        valid = torch.arange(segment_start.shape[1]).unsqueeze(0) < batch.episode_length.unsqueeze(1)
        keep = valid & (count > 0)
        return mean[keep], context_target(segment_context(batch, segment_start)[keep], kind), count[keep], keep

    inputs, target, _, _ = beliefs(*training)
    torch.manual_seed(0)
    layers = [torch.nn.Linear(inputs.shape[1], 128), torch.nn.ReLU(), torch.nn.Linear(128, 128), torch.nn.ReLU()]
    probe = torch.nn.Sequential(*layers, torch.nn.Linear(128, target.shape[1]))
    optimizer = torch.optim.Adam(probe.parameters(), 1e-3)
    generator = torch.Generator().manual_seed(0)
    for _ in range(steps):
        rows = torch.randint(inputs.shape[0], (256,), generator=generator)
        loss = (probe(inputs[rows]) - target[rows]).pow(2).sum(-1).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    inputs, target, count, keep = beliefs(*held_out)
    with torch.no_grad():
        result = {"probe": binned(context_error(probe(inputs), target, kind), count)}
    if exact is not None:
        result["exact"] = binned(context_error(exact[keep], target, kind), count)
    return result


def report(name: str, row: Dict) -> None:
    """One printed line of scores (and one of the context error, where probed)."""
    floor = f"{row['floor']:.3f}" if row["floor"] is not None else "-"
    print(f"{name:>28}: belief {row['belief']:.3f}  best {row['best']:.3f}  floor {floor}  (n {row['n_scored']})")
    for source, bins in row.get("context_error", {}).items():
        text = "  ".join(f"{key}: {value['rms']:.3f} ({value['median']:.3f})" for key, value in bins.items())
        print(f"{'':>28}  context error, {source}, RMS (median) by transitions into the segment: {text}")
    if "calibration" in row:
        text = "  ".join(
            f"x{scale}: " + " / ".join(f"{value:.3f}" for value in bins.values()) for scale, bins in row["calibration"].items()
        )
        print(f"{'':>28}  reward NLL at belief variance x s ({' / '.join(row['calibration']['1'])}): {text}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="ALGO:PATH of a SeCBAD-family model (its policy collects)")
    parser.add_argument("--env", required=True)
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        help="NAME=dict(...) of BeliefVAE arguments (repeatable; none: the model only)",
    )
    parser.add_argument("--n-episodes", type=int, default=300, help="episodes collected (a fifth held out)")
    parser.add_argument("--seed", type=int, default=2000, help="first episode seed (apart from evaluation seeds)")
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=10, help="episodes per update (SeCBADPPO's vae_batch_size)")
    parser.add_argument("--fit-seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--settled", type=int, default=20)
    parser.add_argument(
        "--context-probe", choices=("angle", "value"), help="also probe how precisely the beliefs hold the context"
    )
    parser.add_argument("--kl-weight", type=float, default=0.1, help="the fits' ELBO KL weight (SeCBADPPO's default)")
    parser.add_argument(
        "--decode",
        choices=tuple(DECODE_TARGETS),
        default="segment",
        help="what each prefix's belief decodes in the fits: its whole segment (SeCBADPPO's default), up to it, its own step",
    )
    parser.add_argument("--calibration", action="store_true", help="also score Eq. 6's predictive at scaled belief variances")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    commit = code_commit()  # the code that measures, at the start
    algo, path = args.model.split(":", 1)
    model, env = evaluate.load_with_env(algo, args.env, pathlib.Path(path))
    episodes = collect(model, env, args.n_episodes, args.seed)
    env.close()
    n_held_out = max(1, len(episodes) // 5)
    training, held_out = episodes[:-n_held_out], episodes[-n_held_out:]
    batch, segment_start = EpisodeBuffer.batch(records(held_out), torch.device("cpu"))
    steps = batch.rewards.shape[1]
    floor = np.stack([np.pad(e["floor"], (0, steps - len(e["floor"])), constant_values=np.nan) for e in held_out])
    floor = torch.as_tensor(floor)
    source = model.policy.vae
    base_kwargs = dict(model.policy.vae_kwargs)
    probe_training = EpisodeBuffer.batch(records(training), torch.device("cpu"))
    exact = None
    if args.context_probe and "grid" in held_out[0]:
        exact = exact_posterior_means(held_out, steps, args.context_probe)

    def evaluate_fit(vae: BeliefVAE) -> Dict:
        row = score(vae, batch, segment_start, floor, args.settled)
        if args.context_probe:
            row["context_error"] = context_probe(vae, probe_training, (batch, segment_start), args.context_probe, exact)
        if args.calibration:
            row["calibration"] = predictive_nll(vae, batch, segment_start)
        return row

    results: Dict[str, list] = {"trained model": [evaluate_fit(source)]}
    report("trained model", results["trained model"][0])
    for item in args.variant:
        name, text = item.split("=", 1)
        variant = eval_kwargs(text)
        results[name] = []
        for seed in args.fit_seeds:
            torch.manual_seed(seed)
            vae = BeliefVAE(source.obs_dim, source.action_dim, context_dim=source.context_dim, **{**base_kwargs, **variant})
            fit(vae, training, args.updates, args.batch_size, seed, args.kl_weight, args.decode)
            results[name].append(dict(seed=seed, **evaluate_fit(vae)))
            report(f"{name} seed {seed}", results[name][-1])
    if args.json:
        pathlib.Path(args.json).write_text(
            json.dumps(
                {
                    "env": args.env,
                    "model": args.model,
                    "seed": args.seed,
                    "n_episodes": args.n_episodes,
                    "updates": args.updates,
                    "kl_weight": args.kl_weight,
                    "decode": args.decode,
                    "settled": args.settled,
                    "context_probe": args.context_probe,
                    "base_vae_kwargs": {key: repr(value) for key, value in base_kwargs.items()},
                    "commit": commit,
                    "results": results,
                },
                indent=2,
            )
        )


def eval_kwargs(text: str) -> dict:
    """``dict(a=1, b=(2,))`` or ``{"a": 1}`` as a dict of literals (no code is run)."""
    tree = ast.parse(text, mode="eval").body
    if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
        return {keyword.arg: ast.literal_eval(keyword.value) for keyword in tree.keywords}
    value = ast.literal_eval(tree)
    if not isinstance(value, dict):
        raise SystemExit(f"--variant: expected dict(...) or a dict literal, got {text!r}")
    return value


if __name__ == "__main__":
    main()
