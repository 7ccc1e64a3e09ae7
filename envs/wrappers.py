"""Observation wrappers shared by the SeCBAD environments."""

from typing import Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class OracleContextObservation(gym.Wrapper):
    """Append the segment's latent context ``info["latent_context"]`` to the observation (the
    oracle-PPO baseline, which sees what the other agents must infer).

    Works on any environment with the SeCBAD info contract and a ``latent_context_space``; in a zoo
    YAML: ``env_wrapper: envs.wrappers.OracleContextObservation``.

    :param env: the environment
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        context_space = getattr(env.unwrapped, "latent_context_space", None)
        if not isinstance(env.observation_space, spaces.Box) or not isinstance(context_space, spaces.Box):
            raise ValueError(
                "env: expected a Box observation space and a Box `latent_context_space` on the unwrapped env, "
                f"got {env.observation_space!r} and {context_space!r}"
            )
        observation_space = env.observation_space
        dtype = np.result_type(observation_space.dtype, np.float32)
        self.observation_space = spaces.Box(
            np.concatenate([observation_space.low.ravel(), context_space.low.ravel()]).astype(dtype),
            np.concatenate([observation_space.high.ravel(), context_space.high.ravel()]).astype(dtype),
            dtype=dtype,
        )

    def _augment(self, observation: np.ndarray, info: dict) -> np.ndarray:
        context = np.asarray(info["latent_context"]).ravel()
        return np.concatenate([np.asarray(observation).ravel(), context]).astype(self.observation_space.dtype)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._augment(observation, info), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._augment(observation, info), reward, terminated, truncated, info
