"""A codebook of latents for the exact predictive under the decoder (not in the paper).

:class:`~sb3_secbad.belief.OnlineBeliefEstimator` with a ``codebook`` scores each candidate
segment by the exact posterior predictive under the VAE's decoder with a uniform prior on ``K``
latents, instead of Eq. 6's draws from the encoder's belief (the estimator's module docstring). The
latents should cover the part of the latent space the decoder was trained on: here, the beliefs the
model itself holds on settled segments of its own episodes (the encoder's aggregate posterior),
collected on episodes of their own, neither the validation nor the test set
(:data:`~sb3_secbad.episodes.EPISODE_SETS`' ``"codebook"``).
"""

from typing import TYPE_CHECKING, Optional

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_secbad.episodes import episode_set

if TYPE_CHECKING:
    from sb3_secbad.ppo.secbad_ppo import SeCBADPPO


def settled_beliefs(model: "SeCBADPPO", env: VecEnv, seed: int, n_episodes: int, min_length: int = 20) -> np.ndarray:
    """The belief means of ``model.predict`` (deterministic actions, Eq. 6 without a codebook) at
    every step whose G*_t is at least ``min_length``, on ``n_episodes`` seeded episodes of a
    one-env ``env`` (episode ``i``: seed ``seed + i``).

    :return: ``(N, latent_dim)`` float32
    """
    if env.num_envs != 1:
        raise ValueError(f"env: expected a one-env VecEnv, got {env.num_envs} envs")
    policy = model.policy
    saved = policy.estimator_kwargs.pop("codebook", None)
    try:
        rows = []
        for index in range(n_episodes):
            env.seed(seed + index)
            obs, state, start, done = env.reset(), None, True, False
            while not done:
                action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
                if int(state.estimator.map_length()[0]) >= min_length:
                    rows.append(state.estimator.belief("map")[0][0].cpu().numpy())
                obs, _, dones, _ = env.step(action)
                start, done = False, bool(dones[0])
    finally:
        if saved is not None:
            policy.estimator_kwargs["codebook"] = saved
    if not rows:
        raise ValueError(
            f"min_length: no step of the {n_episodes} episodes had G*_t >= {min_length}; "
            "use more episodes or a smaller min_length"
        )
    return np.stack(rows).astype(np.float32)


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
    if int(size) != size or size < 1:
        raise ValueError(f"size: expected an integer >= 1, got {size!r}")
    episodes = episode_set("codebook")
    seed = episodes.seed if seed is None else seed
    beliefs = settled_beliefs(model, env, seed, episodes.n_episodes if n_episodes is None else n_episodes, min_length)
    if len(beliefs) <= size:
        return beliefs
    rng = np.random.default_rng(seed)
    return beliefs[np.sort(rng.choice(len(beliefs), size=int(size), replace=False))]
