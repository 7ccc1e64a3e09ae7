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
and 0.90 when calibrated).
"""

import argparse
import json
import pathlib
import sys
from typing import Dict

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # evaluate.py, a script beside the package
import evaluate  # noqa: E402
from sb3_secbad.ppo import SeCBADPolicy  # noqa: E402
from sb3_secbad.ppo.policies import OBSERVATION_KEY, PREVIOUS_REWARD_KEY  # noqa: E402

#: the central intervals whose coverage is reported
LEVELS = (0.5, 0.9)


def half_width(predictive: torch.distributions.Distribution, level: float) -> float:
    """Half-width of the central ``level`` interval of a one-element Normal or StudentT, in its
    own units (scipy's Student-t quantile: torch's StudentT has no inverse cdf)."""
    from scipy import stats

    quantile = 0.5 + level / 2
    if isinstance(predictive, torch.distributions.StudentT):
        return float(stats.t.ppf(quantile, float(predictive.df[0])) * predictive.scale[0])
    return float(stats.norm.ppf(quantile) * predictive.stddev[0])


@torch.no_grad()
def held_out_predictions(model, env, n_episodes: int, seed: int) -> Dict[str, np.ndarray]:
    """Rewards, predicted means and stds, log-likelihoods and interval half-widths of every
    transition of ``n_episodes`` seeded episodes."""
    policy: SeCBADPolicy = model.policy
    rewards, means, stds, log_likelihoods, widths = [], [], [], [], []
    for episode in range(n_episodes):
        env.seed(seed + episode)
        obs = env.reset()
        state, start, done = None, True, False
        while not done:
            action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
            belief_mean, _ = state.estimator.belief("map")  # the belief the action was chosen on
            previous_state = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            obs, _, dones, _ = env.step(action)
            done, start = bool(dones[0]), False
            if done:  # the next observation is already the next episode's
                break
            arrived = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            predictive = policy.vae.reward_distribution(previous_state, state.previous_action, arrived, belief_mean)
            reward = float(np.asarray(obs[PREVIOUS_REWARD_KEY]).reshape(-1)[0])
            rewards.append(reward)
            means.append(float(predictive.mean[0]))
            stds.append(float(predictive.stddev[0]))
            log_likelihoods.append(float(predictive.log_prob(torch.tensor([reward]))[0]))
            widths.append([half_width(predictive, level) for level in LEVELS])
    return {
        "reward": np.array(rewards),
        "mean": np.array(means),
        "std": np.array(stds),
        "log_likelihood": np.array(log_likelihoods),
        "half_width": np.array(widths),
    }


def calibration(predictions: Dict[str, np.ndarray]) -> Dict[str, float]:
    """RMS residual, reward std, mean predicted std, NLL and interval coverage."""
    residual = predictions["reward"] - predictions["mean"]
    inside = np.abs(residual)[:, None] <= predictions["half_width"]
    return {
        "n_transitions": int(residual.size),
        "residual_rms": float(np.sqrt(np.mean(residual**2))),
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
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    results = {}
    for item in args.model:
        algo, path = item.split(":", 1)
        run = evaluate.saved_hyperparams(algo, args.env, pathlib.Path(path))
        env = evaluate.make_eval_env(args.env, *run)
        model = evaluate.load_model(algo, pathlib.Path(path), env)
        if not isinstance(model.policy, SeCBADPolicy):
            raise SystemExit(f"--model {item}: not a SeCBAD-family model (no reward decoder)")
        results[item] = calibration(held_out_predictions(model, env, args.n_episodes, args.seed))
        env.close()
        results[item]["decoder_noise"] = model.policy.vae.decoder_noise
    header = f"{'model':<60}{'noise':>16}{'RMS':>8}{'r std':>8}{'pred std':>9}{'NLL':>8}{'cov50':>7}{'cov90':>7}"
    print(header)
    for name, r in results.items():
        print(
            f"{name[-60:]:<60}{r['decoder_noise']:>16}{r['residual_rms']:>8.3f}{r['reward_std']:>8.3f}"
            f"{r['predicted_std']:>9.3f}{r['nll']:>8.3f}{r['coverage_50']:>7.2f}{r['coverage_90']:>7.2f}"
        )
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({"env": args.env, "seed": args.seed, "results": results}, indent=2))


if __name__ == "__main__":
    main()
