"""Calibration of the reward decoder's predictive on held-out transitions (prints; asserts nothing).

    python benchmarks/bench_calibration.py --model secbad_ppo:logs/secbad_ppo/SeCBAD-AntDir-v0_1/SeCBAD-AntDir-v0.zip \\
        --env SeCBAD-AntDir-v0 --n-episodes 5 --seed 200

Each saved SeCBAD-family model runs its own seeded episodes (deterministic actions, in the env its run
was trained on, as ``evaluate.py`` builds it). Before each transition ``(s_{t-1}, a_{t-1}, r_{t-1},
s_t)`` reaches the belief, the reward decoder predicts ``r_{t-1}`` under the belief the policy acts on
(the mean of the trajectory posterior's most probable candidate): a one-step-ahead, held-out
prediction, the quantity whose likelihood weighs the candidates in Eq. 6. Printed per model: the
residual's RMS beside the reward's own std, the std the decoder assumes (1 under unit noise), the
mean negative log-likelihood (nats) and the share of rewards inside the central 50 % and 90 %
intervals of the predictive (a Gaussian, or a Student-t with ``decoder_noise="student_t"``; 0.50
and 0.90 when calibrated). Two columns separate the decoder's own error from the rest: ``oracle``,
the residual RMS under the belief formed from the true current segment (the same VAE, segmented by
``info["segment_start"]``: no detection error in it), and ``floor``, the RMS std of the reward
given the true latent context and the step's ``info``, the noise ``x_t`` induces (Monte Carlo of the
env's ``reward_given_context``; ``-`` where an env declares none). An ``oracle`` far above ``floor``
is the belief model's own error, which no segmentation can remove. Two more say how much of the
context's effect the decoder holds: ``latent``, the RMS over steps of the std of the decoder's mean
over latents drawn from the prior (what Eq. 6's candidates can differ by at that step), beside
``context``, the same std of the env's reward over contexts drawn from the env's own distribution
(``-`` where the env declares no reward function). ``latent`` reads the decoder only where the
prior puts its latents: an encoder whose settled means lie outside the prior's unit ball (AntDir's
do) is read on the edge of what it uses, so ``latent`` below ``context`` alone does not say the
decoder ignores the context; ``slope`` and ``corr`` below read it at the encoder's own beliefs.

The last two say whether the decoder knows the context and shrinks its effect, or does not know it:
on the steps whose true segment has run at least ``--settled`` steps (a settled belief), the
decoder's context effect ``mu(b) - mean_z mu(z)`` (its mean under the true segment's belief ``b``
less its mean over the prior's latents) is regressed on the env's ``r(c) - mean_c' r(c')`` (the
reward at the step's true latent context less its mean over the env's contexts, from
``reward_given_context``). ``slope`` is the regression's slope (1: the decoder moves the reward as
far as the context does; below 1: it shrinks the context's effect, as a regression on a noisy input
does), ``corr`` the correlation (1: it knows the context's effect up to that scale). On the same
steps ``means`` and ``noise`` are the variance of the oracle belief's mean across steps and its own
variance (both summed over the latent's dimensions; the prior's is the latent size): the first far
above the second is a belief whose draws do not blur the context (no errors-in-variables
shrinkage of the decoder).
"""

import argparse
import json
import pathlib
from typing import Dict, Optional

import numpy as np
import torch

from sb3_secbad.belief.estimator import OnlineBeliefEstimator  # noqa: E402
from sb3_secbad.cli import evaluate  # noqa: E402
from sb3_secbad.ppo import SeCBADPolicy  # noqa: E402
from sb3_secbad.ppo.policies import OBSERVATION_KEY, PREVIOUS_REWARD_KEY  # noqa: E402
from sb3_secbad.provenance import code_commit  # noqa: E402

#: the central intervals whose coverage is reported
LEVELS = (0.5, 0.9)
#: the columns read on the settled steps (``context_effect_fit``)
SETTLED_COLUMNS = ("effect_slope", "effect_corr", "settled_means_var", "settled_noise_var")


def half_width(predictive: torch.distributions.Distribution, level: float) -> float:
    """Half-width of the central ``level`` interval of a one-element Normal or StudentT, in its
    own units (scipy's Student-t quantile: torch's StudentT has no inverse cdf)."""
    from scipy import stats

    quantile = 0.5 + level / 2
    if isinstance(predictive, torch.distributions.StudentT):
        return float(stats.t.ppf(quantile, float(predictive.df[0])) * predictive.scale[0])
    return float(stats.norm.ppf(quantile) * predictive.stddev[0])


@torch.no_grad()
def true_segment_estimator(vae, obs) -> OnlineBeliefEstimator:
    """A one-env estimator of the same VAE segmented by the truth (``info["segment_start"]``, passed
    to its later steps), started at an episode's first observation ``obs`` (a dict observation)."""
    estimator = OnlineBeliefEstimator(vae, 1, 0.5, segment_source="oracle")
    first = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
    start = torch.tensor([True])
    estimator.step(first, torch.zeros(1, vae.action_dim), torch.zeros(1), first, start, segment_start=start)
    return estimator


@torch.no_grad()
def held_out_predictions(
    model, env, n_episodes: int, seed: int, floor_draws: int = 256, spread_draws: int = 64
) -> Dict[str, np.ndarray]:
    """Rewards, predicted means and stds, log-likelihoods and interval half-widths of every
    transition of ``n_episodes`` seeded episodes; the mean predicted under the belief formed from
    the true current segment (``oracle_mean``); the std of the decoder's mean over ``spread_draws``
    latents drawn from the prior N(0, I) (``latent_spread``: how far the latent moves this step's
    prediction, what Eq. 6's candidates differ by); and, where the env declares its reward function
    (``reward_given_context``), the std of the reward given the true latent context and the step's
    ``info`` (``floor_std``: the noise that ``x_t`` induces, by Monte Carlo over ``floor_draws``
    draws of it) and over ``spread_draws`` contexts drawn from the env's own context distribution
    (``context_spread``: how far the context moves this step's reward, the ceiling of
    ``latent_spread``); with those, the decoder's and the env's context effects of the step
    (``decoder_effect``, ``context_effect``, the module docstring) and the number of the true
    segment's transitions the oracle belief holds when it predicts the step (``segment_age``)."""
    policy: SeCBADPolicy = model.policy
    vae = policy.vae
    base = env.unwrapped.envs[0].unwrapped
    reward_at = getattr(base, "reward_given_context", None)
    rng = np.random.default_rng(seed)
    columns = ("reward", "mean", "std", "log_likelihood", "half_width", "oracle_mean", "latent_spread")
    columns += ("floor_std", "context_spread", "segment_age", "decoder_effect", "context_effect")
    columns += ("oracle_latent_mean", "oracle_latent_var")
    # the spreads draw from their own streams, so the floor's draws stay those of earlier runs
    generator, context_rng = torch.Generator().manual_seed(seed), np.random.default_rng([seed, 1])
    records: Dict[str, list] = {key: [] for key in columns}
    for episode in range(n_episodes):
        env.seed(seed + episode)
        obs = env.reset()
        oracle = true_segment_estimator(vae, obs)
        state, start, done, seen = None, True, False, 0  # seen: the current segment's steps in the oracle's belief
        while not done:
            action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
            belief_mean, _ = state.estimator.belief("map")  # the belief the action was chosen on
            oracle_mean, oracle_logvar = oracle.belief("map")
            previous_state = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            obs, _, dones, infos = env.step(action)
            done, start = bool(dones[0]), False
            if done:  # the next observation is already the next episode's
                break
            arrived = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            predictive = vae.reward_distribution(previous_state, state.previous_action, arrived, belief_mean)
            reward = float(np.asarray(obs[PREVIOUS_REWARD_KEY]).reshape(-1)[0])
            records["reward"].append(reward)
            records["mean"].append(float(predictive.mean[0]))
            records["std"].append(float(predictive.stddev[0]))
            records["log_likelihood"].append(float(predictive.log_prob(torch.tensor([reward]))[0]))
            records["half_width"].append([half_width(predictive, level) for level in LEVELS])
            oracle_predictive = vae.reward_distribution(previous_state, state.previous_action, arrived, oracle_mean)
            records["oracle_mean"].append(float(oracle_predictive.mean[0]))
            prior_draws = torch.randn(spread_draws, vae.latent_dim, generator=generator)
            repeat = (spread_draws, 1)
            spread = vae.reward_distribution(
                previous_state.repeat(repeat), state.previous_action.repeat(repeat), arrived.repeat(repeat), prior_draws
            )
            records["latent_spread"].append(float(spread.mean.std()))
            info = infos[0]
            seen = 0 if info["segment_start"] else seen
            records["segment_age"].append(seen)
            records["oracle_latent_mean"].append(oracle_mean[0].numpy())
            records["oracle_latent_var"].append(float(oracle_logvar[0].exp().sum()))
            records["decoder_effect"].append(float(oracle_predictive.mean[0] - spread.mean.mean()))
            if reward_at is not None:
                latent = np.asarray(info["latent_context"], dtype=np.float64)
                draws = latent + base.process.noise_std * rng.standard_normal((floor_draws, latent.size))
                records["floor_std"].append(float(np.std([reward_at(info, x) for x in draws])))
                contexts = [base.process.sample_context(context_rng) for _ in range(spread_draws)]
                at_contexts = [reward_at(info, x) for x in contexts]
                records["context_spread"].append(float(np.std(at_contexts)))
                records["context_effect"].append(float(reward_at(info, latent) - np.mean(at_contexts)))
            oracle.step(
                previous_state,
                state.previous_action,
                torch.tensor([reward], dtype=torch.float32),
                arrived,
                segment_start=torch.tensor([bool(info["segment_start"])]),
            )
            seen += 1
    return {key: np.array(values) for key, values in records.items()}


def context_effect_fit(predictions: Dict[str, np.ndarray], settled: int) -> Dict[str, Optional[float]]:
    """Slope and correlation of the decoder's context effect on the env's, over the steps whose
    oracle belief holds at least ``settled`` steps of the true segment (``None`` without an env
    reward function or with fewer than 3 such steps), and on those steps the variance of the oracle
    belief's mean across steps and its mean own variance (``None`` without such steps)."""
    keep = predictions["segment_age"] >= settled
    spread = {
        "settled_means_var": float(predictions["oracle_latent_mean"][keep].var(axis=0).sum()) if keep.any() else None,
        "settled_noise_var": float(predictions["oracle_latent_var"][keep].mean()) if keep.any() else None,
    }
    empty = {"effect_slope": None, "effect_corr": None, "n_settled": int(keep.sum()), **spread}
    if predictions["context_effect"].size == 0:
        return empty
    decoder, context = predictions["decoder_effect"][keep], predictions["context_effect"][keep]
    if context.size < 3 or np.std(context) == 0:
        return empty
    covariance = np.cov(decoder, context)
    return {
        "effect_slope": float(covariance[0, 1] / covariance[1, 1]),
        "effect_corr": float(np.corrcoef(decoder, context)[0, 1]),
        "n_settled": int(context.size),
        **spread,
    }


def calibration(predictions: Dict[str, np.ndarray]) -> Dict[str, float]:
    """RMS residual, reward std, mean predicted std, NLL and interval coverage."""
    residual = predictions["reward"] - predictions["mean"]
    inside = np.abs(residual)[:, None] <= predictions["half_width"]
    floor = predictions["floor_std"]

    def rms(values: np.ndarray):
        return float(np.sqrt(np.mean(values**2))) if values.size else None

    return {
        "n_transitions": int(residual.size),
        "residual_rms": float(np.sqrt(np.mean(residual**2))),
        "oracle_residual_rms": float(np.sqrt(np.mean((predictions["reward"] - predictions["oracle_mean"]) ** 2))),
        "floor_rms": rms(floor),
        "latent_spread_rms": rms(predictions["latent_spread"]),
        "context_spread_rms": rms(predictions["context_spread"]),
        "reward_std": float(np.std(predictions["reward"])),
        "predicted_std": float(np.mean(predictions["std"])),
        "nll": float(-np.mean(predictions["log_likelihood"])),
        "coverage_50": float(np.mean(inside[:, 0])),
        "coverage_90": float(np.mean(inside[:, 1])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", required=True, help="ALGO:PATH of a SeCBAD-family model (repeatable)")
    parser.add_argument("--env", required=True)
    parser.add_argument("--n-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=200, help="first episode seed (keep it apart from evaluation seeds)")
    parser.add_argument("--settled", type=int, default=20, help="fewest segment steps behind a belief in slope, corr")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    commit = code_commit()  # the code that measures, at the start
    results = {}
    for item in args.model:
        algo, path = item.split(":", 1)
        model, env = evaluate.load_with_env(algo, args.env, pathlib.Path(path))
        if not isinstance(model.policy, SeCBADPolicy):
            raise SystemExit(f"--model {item}: not a SeCBAD-family model (no reward decoder)")
        predictions = held_out_predictions(model, env, args.n_episodes, args.seed)
        results[item] = calibration(predictions)
        results[item].update(context_effect_fit(predictions, args.settled))
        env.close()
        results[item]["decoder_noise"] = model.policy.vae.decoder_noise
    header = f"{'model':<60}{'noise':>16}{'RMS':>8}{'oracle':>8}{'floor':>8}{'r std':>8}{'pred std':>9}{'NLL':>8}"
    print(header + f"{'cov50':>7}{'cov90':>7}{'latent':>8}{'context':>8}{'slope':>8}{'corr':>8}{'means':>8}{'noise':>8}")
    for name, r in results.items():
        floor, context = (
            f"{r[key]:>8.3f}" if r[key] is not None else f"{'-':>8}" for key in ("floor_rms", "context_spread_rms")
        )
        print(
            f"{name[-60:]:<60}{r['decoder_noise']:>16}{r['residual_rms']:>8.3f}{r['oracle_residual_rms']:>8.3f}{floor}"
            f"{r['reward_std']:>8.3f}{r['predicted_std']:>9.3f}{r['nll']:>8.3f}{r['coverage_50']:>7.2f}{r['coverage_90']:>7.2f}"
            f"{r['latent_spread_rms']:>8.3f}{context}"
            + "".join(f"{r[key]:>8.2f}" if r[key] is not None else f"{'-':>8}" for key in SETTLED_COLUMNS)
        )
    if args.json:
        pathlib.Path(args.json).write_text(
            json.dumps(
                {
                    "env": args.env,
                    "seed": args.seed,
                    "n_episodes": args.n_episodes,
                    "settled": args.settled,
                    "commit": commit,
                    "results": results,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
