"""Observation wrappers shared by the SeCBAD environments."""

from typing import Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def appended_box(space: spaces.Box, low: np.ndarray, high: np.ndarray) -> spaces.Box:
    """The flattened ``space`` with entries of bounds ``low`` and ``high`` appended, in a float dtype
    (at least float32): the space of an observation that a wrapper extends."""
    dtype = np.result_type(space.dtype, np.float32)
    return spaces.Box(
        np.concatenate([space.low.ravel(), np.asarray(low).ravel()]).astype(dtype),
        np.concatenate([space.high.ravel(), np.asarray(high).ravel()]).astype(dtype),
        dtype=dtype,
    )


class OracleContextObservation(gym.Wrapper):
    """Append the segment's latent context ``info["latent_context"]`` to the observation (the
    oracle-PPO baseline, which sees what the other agents must infer).

    Works on any environment with the SeCBAD info contract and a ``latent_context_space``; in a zoo
    YAML: ``env_wrapper: envs.wrappers.OracleContextObservation``.

    :param env: the environment
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        try:  # on the unwrapped env, or on a wrapper that adds the context (envs.PiecewiseContextWrapper)
            context_space = env.get_wrapper_attr("latent_context_space")
        except AttributeError:
            context_space = None
        if not isinstance(env.observation_space, spaces.Box) or not isinstance(context_space, spaces.Box):
            raise ValueError(
                "env: expected a Box observation space and a Box `latent_context_space` on the env or a wrapper, "
                f"got {env.observation_space!r} and {context_space!r}"
            )
        self.observation_space = appended_box(env.observation_space, context_space.low, context_space.high)

    def _augment(self, observation: np.ndarray, info: dict) -> np.ndarray:
        context = np.asarray(info["latent_context"]).ravel()
        return np.concatenate([np.asarray(observation).ravel(), context]).astype(self.observation_space.dtype)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._augment(observation, info), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._augment(observation, info), reward, terminated, truncated, info


class PreviousRewardObservation(gym.Wrapper):
    """Turn the observation into ``{"observation": obs, "previous_reward": [r_{t-1}]}`` (0 at reset).

    SeCBAD's belief is updated from transitions ``(s_{t-1}, a_{t-1}, r_{t-1}, s_t)``; a policy's
    ``predict`` never receives the reward, so it arrives with the next observation. The reward the
    agent is trained on is unchanged. In a zoo YAML: ``env_wrapper: envs.PreviousRewardObservation``.

    :param env: an environment with a flat ``Box`` observation space
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
            raise ValueError(f"env: expected a flat Box observation space, got {env.observation_space!r}")
        self.observation_space = spaces.Dict(
            {
                "observation": env.observation_space,
                "previous_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            }
        )

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = self.env.reset(seed=seed, options=options)
        return {"observation": observation, "previous_reward": np.zeros(1, np.float32)}, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        wrapped = {"observation": observation, "previous_reward": np.array([reward], np.float32)}
        return wrapped, reward, terminated, truncated, info


class StepVelocityObservation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Append the torso's velocity over the step (``info["x_velocity"]`` and the other ``keys``) to
    the observation: the velocity the MuJoCo tasks' reward reads, which their observation holds only
    at the step's end (``qvel``). Zeros at reset.

    A diagnostic, not a benchmark setting: it tells how much of the gap between the learned
    posterior and the oracle-model bound (``envs.likelihood``) is the velocity that the observation
    does not hold, since with it the reward is a function of what the agent sees. Put it inside
    :class:`PreviousRewardObservation`; in a zoo YAML:
    ``env_wrapper: [envs.StepVelocityObservation, envs.PreviousRewardObservation]``.

    :param env: an environment with a flat ``Box`` observation space
    :param keys: the ``info`` entries to append, in order (HalfCheetah's info has no ``y_velocity``)
    """

    def __init__(self, env: gym.Env, keys: Sequence[str] = ("x_velocity", "y_velocity")):
        gym.utils.RecordConstructorArgs.__init__(self, keys=keys)  # the callbacks rebuild it from these
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
            raise ValueError(f"env: expected a flat Box observation space, got {env.observation_space!r}")
        keys = (keys,) if isinstance(keys, str) else tuple(keys)
        if not keys or not all(isinstance(key, str) for key in keys):
            raise ValueError(f"keys: expected a non-empty sequence of info keys, got {keys!r}")
        self.keys = keys
        unbounded = np.full(len(keys), np.inf)
        self.observation_space = appended_box(env.observation_space, -unbounded, unbounded)

    def _augment(self, observation: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(observation), velocity]).astype(self.observation_space.dtype)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._augment(observation, np.zeros(len(self.keys))), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        missing = [key for key in self.keys if key not in info]
        if missing:
            raise KeyError(f"keys: the step's info has no {missing}; it has {sorted(info)}")
        velocity = np.array([float(info[key]) for key in self.keys])
        return self._augment(observation, velocity), reward, terminated, truncated, info
