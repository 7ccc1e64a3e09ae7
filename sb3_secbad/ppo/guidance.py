"""Context guidance, a rollout layer of its own under :class:`~sb3_secbad.ppo.belief_vec_env.BeliefVecEnv`.

Each training episode is guided with a probability that the algorithm anneals to 0 (an SB3
schedule of the remaining progress, fixed per rollout by :meth:`ContextGuidanceVecEnv.start_rollout`).
A guided episode's observations carry ``context_hint`` = (the true context ``info["context"]``
normalised with the env's ``context_prior``, 1); an unguided one's carry zeros. The policy can then
learn to act on the context (to walk in the direction) before its belief knows it.

Guided episodes must not reach the VAE, whose data has to show how the unguided agent's own
behaviour reveals the context (a guided agent's motion would itself give the context away): the
layer marks the last step of every episode with ``info["guided_episode"]``, and the belief layer
above keeps the marked ones from the VAE's buffer. Not in the paper, off by default.
"""

from typing import Dict, List, Optional, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_secbad.ppo.policies import CONTEXT_HINT_KEY

#: the info key of an episode's last step that says whether the episode was guided
GUIDED_EPISODE_KEY = "guided_episode"


def reset_infos(venv: VecEnv) -> List[dict]:
    """The reset info of every env's current episode (kept by SB3's base VecEnv), for the rollout
    layers above it."""
    return list(getattr(venv.unwrapped, "reset_infos", [{} for _ in range(venv.num_envs)]))


class ContextGuidanceVecEnv(VecEnvWrapper):
    """Adds ``context_hint`` to the observations of guided episodes (the module docstring).

    :param venv: the training env (Dict observations, ``info["context"]`` on every step and reset)
    :param context_scale: ``(mean, std)`` that normalise the context
    :param schedule: probability that a new episode is guided, against the remaining progress (SB3's
        convention, 1 at the start)
    :param seed: seed of the draws that decide which episodes are guided
    :param progress_remaining: the remaining progress until the first :meth:`start_rollout` (it sets
        the guidance of the episodes that the first ``reset`` starts)
    :param logger: the SB3 logger the share of guided episodes goes to (``record_mean``)
    """

    def __init__(
        self,
        venv: VecEnv,
        context_scale: Sequence[np.ndarray],
        schedule: Schedule,
        seed: Optional[int] = None,
        progress_remaining: float = 1.0,
        logger: Optional[Logger] = None,
    ):
        if not isinstance(venv.observation_space, spaces.Dict):
            raise ValueError(f"venv: expected Dict observations, got {venv.observation_space}")
        center, scale = (np.asarray(x, dtype=np.float32).reshape(-1) for x in context_scale)
        if center.shape != scale.shape:
            raise ValueError(f"context_scale: expected a mean and a std of one shape, got {center.shape} and {scale.shape}")
        hint_space = spaces.Box(-np.inf, np.inf, (center.size + 1,), np.float32)
        super().__init__(venv, observation_space=spaces.Dict({**venv.observation_space.spaces, CONTEXT_HINT_KEY: hint_space}))
        self.center, self.scale = center, scale
        self.schedule = schedule
        self.logger = logger
        #: whether each env's current episode is guided
        self.guided = np.zeros(venv.num_envs, dtype=bool)
        self._rng = np.random.default_rng(seed)
        self.start_rollout(progress_remaining)

    def start_rollout(self, progress_remaining: float) -> None:
        """Fix the guidance probability of the rollout that starts now.

        :param progress_remaining: 1 at the start of training, 0 at its end (SB3's convention)
        """
        #: probability that an episode starting in this rollout is guided by the true context
        self.guidance_probability = float(self.schedule(progress_remaining))

    @staticmethod
    def _contexts(infos: List[dict]) -> np.ndarray:
        """``(n, context_dim)`` the contexts of the infos."""
        if any("context" not in info for info in infos):
            raise ValueError("context_hint: guiding episodes needs info['context'] from the env (the SeCBAD info contract)")
        return np.stack([np.asarray(info["context"], dtype=np.float32).reshape(-1) for info in infos])

    def _hint(self, contexts: np.ndarray, guided: np.ndarray) -> np.ndarray:
        """The hints of episodes with these contexts: (normalised context, 1) where guided, zeros elsewhere."""
        hint = np.concatenate([(contexts - self.center) / self.scale, np.ones((len(guided), 1), np.float32)], axis=1)
        return (hint * guided[:, None]).astype(np.float32)

    def _draw(self, mask: np.ndarray) -> None:
        """Decide for the masked envs' new episodes whether they are guided."""
        self.guided[mask] = self._rng.random(int(mask.sum())) < self.guidance_probability

    def reset(self) -> Dict[str, np.ndarray]:
        obs = self.venv.reset()
        self._draw(np.ones(self.num_envs, dtype=bool))
        return {**obs, CONTEXT_HINT_KEY: self._hint(self._contexts(reset_infos(self.venv)), self.guided)}

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        contexts = self._contexts(infos)
        done_mask = np.asarray(dones, dtype=bool)
        for env in np.flatnonzero(done_mask):
            infos[env][GUIDED_EPISODE_KEY] = bool(self.guided[env])
            if self.logger is not None:
                self.logger.record_mean("belief/guided_episodes", float(self.guided[env]))
            terminal = infos[env].get("terminal_observation")
            if terminal is not None:  # the finished episode's hint, for PPO's bootstrap
                terminal[CONTEXT_HINT_KEY] = self._hint(contexts[env : env + 1], self.guided[env : env + 1])[0]
        if done_mask.any():
            self._draw(done_mask)
            contexts = np.where(done_mask[:, None], self._contexts(reset_infos(self.venv)), contexts)
        return {**obs, CONTEXT_HINT_KEY: self._hint(contexts, self.guided)}, rewards, dones, infos
