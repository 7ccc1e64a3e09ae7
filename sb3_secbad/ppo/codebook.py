"""A codebook of latents for the exact predictive under the decoder (not in the paper).

:class:`~sb3_secbad.belief.OnlineBeliefEstimator` with a ``codebook`` scores each candidate
segment by the exact posterior predictive under the VAE's decoder with a uniform prior on ``K``
latents, instead of Eq. 6's draws from the encoder's belief (the estimator's module docstring). The
latents should cover the part of the latent space the decoder was trained on: here, the beliefs the
model itself holds on settled segments of its own episodes (the encoder's aggregate posterior),
collected on episodes of their own, neither the validation nor the test set
(:data:`~sb3_secbad.episodes.EPISODE_SETS`' ``"codebook"``).

The same episodes can also pick the trajectory posterior's ``noise_scale`` (a factor on the
decoders' std in its scores, not in the paper): the scale under which the model, its codebook
and its segment-length prior give the recorded transitions the highest evidence
``log p(e_1:T)`` (the filter's normaliser, summed over episodes; type-II maximum likelihood). A
decoder noise learned in training is fitted to the residuals under the training segmentation
and the encoder's beliefs, which a codebook does not use: the evidence asks the same question of
the scoring that ``predict`` does, with no change-point labels.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING, List, Optional, Sequence, Tuple

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv

from sb3_secbad.episodes import episode_set
from sb3_secbad.ppo.policies import PREVIOUS_REWARD_KEY
from sb3_secbad.validation import check_positive_array

if TYPE_CHECKING:
    from sb3_secbad.ppo.secbad_ppo import SeCBADPPO

#: the default grid of :func:`fit_noise_scale`: 2^(k/2) for k = -6 .. 1
NOISE_SCALES = tuple(float(2.0 ** (k / 2)) for k in range(-6, 2))


@dataclass
class EpisodeInputs:
    """What the estimator of ``predict`` absorbed over one episode, step by step (step 0 is the
    episode's first observation: no transition, zeros for the previous state and action).

    :param prev_obs: ``(T, obs_dim)`` s_{t-1}
    :param action: ``(T, action_dim)`` a_{t-1} as the VAE sees it
    :param reward: ``(T,)`` r_{t-1}
    :param obs: ``(T, obs_dim)`` s_t
    """

    prev_obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    obs: torch.Tensor

    def __len__(self) -> int:
        return len(self.obs)


def play_episodes(
    model: "SeCBADPPO", env: VecEnv, seed: int, n_episodes: int, min_length: int = 20
) -> Tuple[np.ndarray, List[EpisodeInputs]]:
    """Run ``model.predict`` (deterministic actions, Eq. 6 without a codebook) on ``n_episodes``
    seeded episodes of a one-env ``env`` (episode ``i``: seed ``seed + i``).

    :return: the belief means at every step whose G*_t is at least ``min_length``
        (``(N, latent_dim)`` float32; an error names ``min_length`` where there is none) and each
        episode's estimator inputs
    """
    if env.num_envs != 1:
        raise ValueError(f"env: expected a one-env VecEnv, got {env.num_envs} envs")
    policy = model.policy
    saved = policy.estimator_kwargs.pop("codebook", None)
    rows, episodes = [], []
    try:
        for index in range(n_episodes):
            env.seed(seed + index)
            obs, state, start, done = env.reset(), None, True, False
            steps = []
            while not done:
                previous = (None, None) if state is None else (state.previous_obs, state.previous_action)
                action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
                previous_obs = torch.zeros_like(state.previous_obs) if start else previous[0]
                previous_action = torch.zeros_like(state.previous_action) if start else previous[1]
                reward = torch.as_tensor(np.asarray(obs[PREVIOUS_REWARD_KEY], dtype=np.float32).reshape(1))
                steps.append((previous_obs, previous_action, reward, state.previous_obs))
                if int(state.estimator.map_length()[0]) >= min_length:
                    rows.append(state.estimator.belief("map")[0][0].cpu().numpy())
                obs, _, dones, _ = env.step(action)
                start, done = False, bool(dones[0])
            episodes.append(EpisodeInputs(*(torch.cat(column).to(policy.device) for column in zip(*steps))))
    finally:
        if saved is not None:
            policy.estimator_kwargs["codebook"] = saved
    if not rows:
        raise ValueError(
            f"min_length: no step of the {n_episodes} episodes had G*_t >= {min_length}; "
            "use more episodes or a smaller min_length"
        )
    return np.stack(rows).astype(np.float32), episodes


def settled_beliefs(model: "SeCBADPPO", env: VecEnv, seed: int, n_episodes: int, min_length: int = 20) -> np.ndarray:
    """The belief means of :func:`play_episodes` at every step whose G*_t is at least
    ``min_length``.

    :return: ``(N, latent_dim)`` float32
    """
    return play_episodes(model, env, seed, n_episodes, min_length)[0]


def collect_codebook(
    model: "SeCBADPPO",
    env: VecEnv,
    size: int = 1024,
    seed: Optional[int] = None,
    n_episodes: Optional[int] = None,
    min_length: int = 20,
) -> np.ndarray:
    """``size`` latents drawn without replacement (seeded) from :func:`settled_beliefs` (all of
    them where there are fewer).

    :param size: latents in the codebook
    :param seed: first episode's seed (default: the ``"codebook"`` episode set's)
    :param n_episodes: episodes to collect from (default: the set's)
    :param min_length: the G*_t a step needs to count as settled
    :return: ``(K, latent_dim)`` float32
    """
    return collect_codebook_and_episodes(model, env, size, seed, n_episodes, min_length)[0]


def collect_codebook_and_episodes(
    model: "SeCBADPPO",
    env: VecEnv,
    size: int = 1024,
    seed: Optional[int] = None,
    n_episodes: Optional[int] = None,
    min_length: int = 20,
) -> Tuple[np.ndarray, List[EpisodeInputs]]:
    """:func:`collect_codebook` (same arguments), and the estimator inputs of the episodes it
    played (:func:`play_episodes`)."""
    if isinstance(size, bool) or int(size) != size or size < 1:
        raise ValueError(f"size: expected an integer >= 1, got {size!r}")
    episodes = episode_set("codebook")
    seed = episodes.seed if seed is None else seed
    n_episodes = episodes.n_episodes if n_episodes is None else n_episodes
    beliefs, inputs = play_episodes(model, env, seed, n_episodes, min_length)
    if len(beliefs) <= size:
        return beliefs, inputs
    rng = np.random.default_rng(seed)
    return beliefs[np.sort(rng.choice(len(beliefs), size=int(size), replace=False))], inputs


@torch.no_grad()
def trajectory_log_evidence(
    model: "SeCBADPPO", episodes: Sequence[EpisodeInputs], noise_scales: Sequence[float] = NOISE_SCALES
) -> np.ndarray:
    """The evidence ``sum over episodes of log p(e_1:T)`` of the recorded transitions under the
    trajectory posterior of ``predict`` (the model's settings, its codebook if it has one), for
    each noise scale: one estimator whose environments are the scales, the episode's inputs
    repeated in each.

    :param episodes: from :func:`play_episodes`
    :param noise_scales: factors on the decoders' std
    :return: ``(len(noise_scales),)`` float64
    """
    scales = check_positive_array("noise_scales", np.asarray(noise_scales, dtype=np.float64), len(noise_scales))
    policy = model.policy
    total = np.zeros(len(scales))
    for episode in episodes:
        estimator = policy.make_estimator(len(scales), segment_source=policy.predict_source, noise_scale=scales)
        generator = torch.Generator(device=policy.device).manual_seed(0)
        for step in range(len(episode)):
            prev_obs, action, reward, obs = (
                column[step : step + 1].expand(len(scales), *column.shape[1:])
                for column in (episode.prev_obs, episode.action, episode.reward, episode.obs)
            )
            start = torch.full((len(scales),), step == 0, device=policy.device)
            estimator.step(prev_obs, action, reward, obs, start, generator=generator)
        total += estimator.filter.log_evidence.double().cpu().numpy()
    return total


def fit_noise_scale(
    model: "SeCBADPPO", episodes: Sequence[EpisodeInputs], noise_scales: Sequence[float] = NOISE_SCALES
) -> Tuple[float, np.ndarray]:
    """The noise scale of ``noise_scales`` with the highest :func:`trajectory_log_evidence` (the
    first of equals).

    :return: the scale and the evidence of every scale
    """
    evidence = trajectory_log_evidence(model, episodes, noise_scales)
    return float(noise_scales[int(np.argmax(evidence))]), evidence
