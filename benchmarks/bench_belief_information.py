"""How much of the reward the encoder's belief holds: fresh regressions on a policy's transitions
(prints; asserts nothing).

    python benchmarks/bench_belief_information.py --model secbad_ppo:logs/.../SeCBAD-CheetahVel-v0.zip \\
        --env SeCBAD-CheetahVel-v0 --n-episodes 40 --seed 1000

A saved SeCBAD-family model runs its seeded episodes (stochastic actions, for varied transitions) in
the env its run was trained on. Beside it the same VAE forms the belief of the *true* current segment
(segmented by ``info["segment_start"]``: no detection error). Fresh MLPs (256, 256), fit on 80 % of
the transitions and scored on the rest, predict the reward from ``(s_{t-1}, a_{t-1}, s_t)`` and

- the true latent context: what a decoder can reach when the belief holds the context exactly;
- the belief's mean for the true segment: what the belief holds of the context;

and the model's own reward decoder at the latent that fits each true segment best (one latent per
segment, fit by Adam to the segment's training transitions, scored on its held-out ones): what the
decoder can reach with a perfect encoder (near the decoder under the belief, the decoder's
function is the limit; far below it, the encoder's belief is); for a model with a codebook, also at
the codebook entry that fits each true segment best: what the codebook's exact scoring can reach,
and (MuJoCo tasks) on the first 5 steps after each effective change, per quartile of its size, how
much the decoder at the two segments' best entries predicts the reward to change and how much
evidence per step that gives the new segment, beside the same for the exact conditional means of
the env's reward (``task_moments``; privileged): a decoder that blurs nearby contexts predicts too
small a change, so small changes win too late; the RMS of the decoder's mean at the best entries
minus the exact mean (the decoder's own error, apart from the context noise); and the lag-one
autocorrelation of the residuals within a segment at the best entries and at the exact means
(errors that persist along a segment look like a change to a scoring that takes them as
independent);

and, on the MuJoCo tasks, the torso's x velocity over the step (``info["x_velocity"]``) from
``(s_{t-1}, a_{t-1}, s_t)`` alone. Printed: each test RMS and that of the model's own reward
decoder under the true segment's belief (the noise floor is ``bench_calibration.py``'s). A
regression from the belief far above the one from the context says the encoder, not the decoder,
loses the context.
"""

import argparse
import json
import pathlib
from typing import Any, Dict, List, Tuple

import numpy as np
import torch
from bench_calibration import true_segment_estimator  # noqa: E402  (a script beside this one)

from sb3_secbad.cli import evaluate  # noqa: E402
from sb3_secbad.inference.metrics import context_change_size  # noqa: E402
from sb3_secbad.ppo.policies import OBSERVATION_KEY, PREVIOUS_REWARD_KEY  # noqa: E402
from sb3_secbad.provenance import code_commit  # noqa: E402


@torch.no_grad()
def collect(model, env, n_episodes: int, seed: int) -> Dict[str, torch.Tensor]:
    """Every transition of ``n_episodes`` seeded episodes with the true segment's belief mean."""
    vae = model.policy.vae
    base = env.unwrapped.envs[0].unwrapped
    # the exact conditional mean of the reward, on the MuJoCo tasks that declare their reward's likelihood
    exact = getattr(base, "declares_reward_likelihood", False) and hasattr(base, "task_moments")
    columns = ("prev_obs", "action", "obs", "reward", "latent", "belief", "velocity", "decoded", "segment")
    columns += ("previous_latent", "segment_step", "exact_mean", "exact_mean_previous")
    records: Dict[str, list] = {key: [] for key in columns}
    segment = -1
    for episode in range(n_episodes):
        segment, first = segment + 1, True
        previous_latent, current_latent, segment_step = None, None, 0
        env.seed(seed + episode)
        obs = env.reset()
        oracle = true_segment_estimator(vae, obs)
        state, start = None, True
        while True:
            action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=False)
            belief, _ = oracle.belief("map")
            previous = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            obs, _, dones, infos = env.step(action)
            if dones[0]:  # the next observation is already the next episode's
                break
            start, info = False, infos[0]
            arrived = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32)
            reward = float(np.asarray(obs[PREVIOUS_REWARD_KEY]).reshape(-1)[0])
            decoded = vae.reward_distribution(previous, state.previous_action, arrived, belief).mean
            values = (previous[0], state.previous_action[0], arrived[0], reward, info["latent_context"], belief[0])
            latent = np.asarray(info["latent_context"], dtype=np.float64).reshape(-1)
            if bool(info["segment_start"]) and not first:  # a new segment inside the episode
                segment, previous_latent, segment_step = segment + 1, current_latent, 0
            current_latent, first = latent, False
            before = [] if previous_latent is None else [previous_latent]  # the segment before this one's
            means = np.full(2, np.nan)
            if exact:  # the reward's exact mean under this segment's context and the one before
                moments = base.task_moments(info, np.stack([latent] + before))[0]
                means[: len(moments)] = moments + (float(reward) - float(info["reward_task"]))
            previous_context = before[0] if before else np.full_like(latent, np.nan)
            extra = (info.get("x_velocity", np.nan), float(decoded[0]), segment, previous_context, segment_step, *means)
            for key, value in zip(columns, values + extra):
                records[key].append(np.asarray(value, dtype=np.float32))
            segment_step += 1
            segment_start = torch.tensor([bool(info["segment_start"])])
            oracle.step(previous, state.previous_action, torch.tensor([reward]), arrived, segment_start=segment_start)
    return {key: torch.as_tensor(np.stack(values)) for key, values in records.items()}


def fit_rms(inputs: torch.Tensor, target: torch.Tensor, split: Tuple[torch.Tensor, torch.Tensor], epochs: int) -> float:
    """Test RMS of a fresh MLP (256, 256) fit by Adam on standardised inputs (seeded)."""
    train, test = split
    torch.manual_seed(0)
    mean, std = inputs[train].mean(0), inputs[train].std(0) + 1e-6
    scaled = (inputs - mean) / std
    layers = [torch.nn.Linear(inputs.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU()]
    network = torch.nn.Sequential(*layers, torch.nn.Linear(256, 1))
    optimizer = torch.optim.Adam(network.parameters(), 1e-3)
    generator = torch.Generator().manual_seed(0)
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=generator)]
        for begin in range(0, len(order), 256):
            batch = order[begin : begin + 256]
            loss = ((network(scaled[batch]).squeeze(-1) - target[batch]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        return float(((network(scaled[test]).squeeze(-1) - target[test]) ** 2).mean().sqrt())


def fit_segment_latents(
    vae, step: Tuple[torch.Tensor, ...], target: torch.Tensor, segment: torch.Tensor, fit_rows: torch.Tensor, n_steps: int
) -> torch.Tensor:
    """The reward decoder's mean for every row of ``step`` (``(prev_obs, action, obs)``, one row per
    transition) at one latent per ``segment`` id, the latents fit by Adam (lr 0.05, from the prior's
    mean) to the squared error against ``target`` on ``fit_rows``; the decoder is frozen during the
    fit and its parameters left as they were."""
    latents = torch.zeros(int(segment.max()) + 1, vae.latent_dim, requires_grad=True)
    optimizer = torch.optim.Adam([latents], 0.05)
    trainable = [parameter for parameter in vae.parameters() if parameter.requires_grad]
    fit_step, fit_target, fit_segment = tuple(x[fit_rows] for x in step), target[fit_rows], segment[fit_rows]
    for parameter in trainable:
        parameter.requires_grad_(False)
    try:
        for _ in range(n_steps):
            predicted = vae.reward_distribution(*fit_step, latents[fit_segment]).mean.reshape(-1)
            loss = ((predicted - fit_target) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    finally:
        for parameter in trainable:
            parameter.requires_grad_(True)
    with torch.no_grad():
        return vae.reward_distribution(*step, latents[segment]).mean.reshape(-1)


def best_latent_rms(vae, data: Dict[str, torch.Tensor], split: Tuple[torch.Tensor, torch.Tensor], steps: int) -> float:
    """Test RMS of the model's reward decoder at one latent per true segment fit to the segments'
    training transitions (:func:`fit_segment_latents`)."""
    train, test = split
    step = (data["prev_obs"], data["action"], data["obs"])
    predicted = fit_segment_latents(vae, step, data["reward"], data["segment"].long(), train, steps)
    return float(((predicted - data["reward"])[test] ** 2).mean().sqrt())


def best_codebook_entry_rms(own: torch.Tensor, data: Dict[str, torch.Tensor], test: torch.Tensor) -> float:
    """Test RMS of the model's reward decoder at the codebook entry that fits each true segment's
    training transitions best (:func:`best_codebook_entries`; ``own``: the decoder's mean of every
    row at its segment's entry): what the codebook's scoring can reach with the right entry,
    beside :func:`best_latent_rms`'s free latent."""
    return float(((own[test] - data["reward"][test]) ** 2).mean().sqrt())


@torch.no_grad()
def best_codebook_entries(
    vae, codebook: torch.Tensor, data: Dict[str, torch.Tensor], train: torch.Tensor, chunk: int = 256
) -> Tuple[torch.Tensor, torch.Tensor]:
    """The reward decoder's mean of every transition at every codebook entry, ``(N, K)``, and the
    entry of least squared error on each true segment's ``train`` rows, ``(n_segments,)``."""
    predicted = torch.cat(
        [
            vae.reward_mean(
                data["prev_obs"][rows, None],
                data["action"][rows, None],
                data["obs"][rows, None],
                codebook.expand(len(rows), *codebook.shape),
            )
            for rows in torch.arange(len(data["reward"])).split(chunk)
        ]
    )  # (N, K)
    segment = data["segment"].long()
    squared = (predicted[train] - data["reward"][train, None]) ** 2
    errors = torch.zeros(int(segment.max()) + 1, codebook.shape[0]).index_add_(0, segment[train], squared)
    return predicted, errors.argmin(dim=1)


def contrast_by_change_size(
    own: np.ndarray,
    previous: np.ndarray,
    data: Dict[str, torch.Tensor],
    change_spec: Dict[str, Any],
    first_steps: int = 5,
) -> List[Dict[str, float]]:
    """On the first ``first_steps`` transitions of every segment that follows an effective change,
    per quartile of the change's size: the root mean square of the predicted change of the reward,
    ``own - previous`` (the predictions under the segment's and the previous segment's context), for
    the given predictions and for the exact conditional means; and the mean of
    ``(r - previous)^2 - (r - own)^2``, twice a Gaussian's log evidence per step for the new segment
    over the old one at unit variance (divide by ``sigma^2``). A predictor that blurs nearby contexts
    predicts small changes of the reward and gains little evidence for small changes.

    :param own: ``(N,)`` the predictions under each row's own segment
    :param previous: ``(N,)`` under the segment before it
    """
    reward = data["reward"].numpy().astype(np.float64)
    exact_own, exact_previous = (data[key].numpy().astype(np.float64) for key in ("exact_mean", "exact_mean_previous"))
    latent, before = data["latent"].numpy(), data["previous_latent"].numpy()
    rows = np.flatnonzero((data["segment_step"].numpy() < first_steps) & np.isfinite(before).all(axis=1))
    sizes = context_change_size(before[rows], latent[rows], change_spec.get("period"))
    effective = sizes > change_spec.get("threshold", 0.0)
    rows, sizes = rows[effective], sizes[effective]
    if len(rows) == 0:
        return []
    edges = np.quantile(sizes, [0.0, 0.25, 0.5, 0.75, 1.0])
    bins = np.clip(np.searchsorted(edges, sizes, side="right") - 1, 0, 3)
    quartiles = []
    for index in range(4):
        chosen = rows[bins == index]
        if len(chosen) == 0:
            continue
        entry = {"size_low": float(edges[index]), "size_high": float(edges[index + 1]), "n_rows": int(len(chosen))}
        for name, (mine, theirs) in (("model", (own, previous)), ("exact", (exact_own, exact_previous))):
            change = mine[chosen] - theirs[chosen]
            gain = (reward[chosen] - theirs[chosen]) ** 2 - (reward[chosen] - mine[chosen]) ** 2
            entry[f"{name}_predicted_change_rms"] = float(np.sqrt(np.mean(change**2)))
            entry[f"{name}_evidence_numerator"] = float(np.mean(gain))
        quartiles.append(entry)
    return quartiles


def lag_one_autocorrelation(residual: np.ndarray, segment: np.ndarray) -> float:
    """The correlation of consecutive residuals of the same segment (pooled over segments, each
    segment's residuals centred on its own mean): near 0 for errors independent from step to step,
    near 1 for errors that persist along a segment."""
    residual = np.asarray(residual, dtype=np.float64)
    centred = residual - (np.bincount(segment, residual) / np.bincount(segment))[segment]
    same = segment[1:] == segment[:-1]
    first, second = centred[:-1][same], centred[1:][same]
    return float(np.sum(first * second) / np.sqrt(np.sum(first**2) * np.sum(second**2)))


def print_contrast(quartiles: List[Dict[str, float]]) -> None:
    """The contrast table of :func:`contrast_by_change_size`: the predicted change and the evidence
    numerator of the decoder at the best codebook entries and of the exact means, per quartile."""
    print("first 5 steps after a change:  predicted change rms   evidence numerator")
    print(f"{'change size':>20}{'rows':>6}{'model':>9}{'exact':>9}{'model':>10}{'exact':>9}")
    for entry in quartiles:
        print(
            f"{entry['size_low']:>9.3f} - {entry['size_high']:<7.3f}{entry['n_rows']:>6}"
            f"{entry['model_predicted_change_rms']:>9.3f}{entry['exact_predicted_change_rms']:>9.3f}"
            f"{entry['model_evidence_numerator']:>10.3f}{entry['exact_evidence_numerator']:>9.3f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="ALGO:PATH of a SeCBAD-family model")
    parser.add_argument("--env", required=True)
    parser.add_argument("--n-episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1000, help="first episode seed (apart from evaluation seeds)")
    parser.add_argument("--epochs", type=int, default=300)
    parser.add_argument("--latent-steps", type=int, default=500, help="Adam steps of the best-latent fit")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    commit = code_commit()  # the code that measures, at the start
    algo, path = args.model.split(":", 1)
    model, env = evaluate.load_with_env(algo, args.env, pathlib.Path(path))
    data = collect(model, env, args.n_episodes, args.seed)
    n = data["reward"].shape[0]
    order = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    split = (order[: int(0.8 * n)], order[int(0.8 * n) :])
    step = torch.cat([data["prev_obs"], data["action"], data["obs"]], dim=1)
    reward = data["reward"]
    results = {
        "n_transitions": n,
        "reward_std": float(reward.std()),
        "from_true_context": fit_rms(torch.cat([step, data["latent"]], 1), reward, split, args.epochs),
        "from_true_segment_belief": fit_rms(torch.cat([step, data["belief"]], 1), reward, split, args.epochs),
        "model_decoder_true_segment": float(((data["decoded"] - reward)[split[1]] ** 2).mean().sqrt()),
        "model_decoder_best_latent": best_latent_rms(model.policy.vae, data, split, args.latent_steps),
    }
    codebook = model.policy.estimator_kwargs.get("codebook")
    if codebook is not None:
        codebook = torch.as_tensor(codebook, dtype=torch.float32)
        predicted, best = best_codebook_entries(model.policy.vae, codebook, data, split[0])
        segment = data["segment"].long()
        rows = torch.arange(len(segment))
        own = predicted[rows, best[segment]]
        results["model_decoder_best_codebook_entry"] = best_codebook_entry_rms(own, data, split[1])
        change_spec = getattr(env.unwrapped.envs[0].unwrapped, "change_spec", None)
        if torch.isfinite(data["exact_mean"]).all() and change_spec is not None:
            results["exact_mean_rms"] = float(((data["exact_mean"] - reward) ** 2).mean().sqrt())
            # the decoder's own error: its mean at the best entries against the exact conditional mean
            results["best_codebook_entry_minus_exact_mean_rms"] = float(
                ((own - data["exact_mean"])[split[1]] ** 2).mean().sqrt()
            )
            own = own.numpy()
            previous = predicted[rows, best[(segment - 1).clamp(min=0)]].numpy()  # used only after a change
            ids = segment.numpy()
            results["best_codebook_entry_residual_autocorrelation"] = lag_one_autocorrelation(reward.numpy() - own, ids)
            results["exact_mean_residual_autocorrelation"] = lag_one_autocorrelation(
                (reward - data["exact_mean"]).numpy(), ids
            )
            results["contrast_by_change_size"] = contrast_by_change_size(own, previous, data, change_spec)
    if torch.isfinite(data["velocity"]).all():
        results["velocity_from_step"] = fit_rms(step, data["velocity"], split, args.epochs)
    env.close()
    for key, value in results.items():
        if key == "contrast_by_change_size":
            print_contrast(value)
        else:
            print(f"{key:>28}: {value:.3f}" if isinstance(value, float) else f"{key:>28}: {value}")
    if args.json:
        header = {"env": args.env, "model": args.model, "seed": args.seed, "n_episodes": args.n_episodes, "commit": commit}
        header.update(epochs=args.epochs, latent_steps=args.latent_steps)
        pathlib.Path(args.json).write_text(json.dumps({**header, **results}, indent=2))


if __name__ == "__main__":
    main()
