"""The paper's five MuJoCo tasks with piecewise-stable context (appendix "Environment Details").

Each task subclasses the gymnasium v5 environment, keeps its control cost, contact cost, survive
bonus and termination, and replaces the forward-reward term by a task term computed from the step
info and the per-step noisy context ``x_t`` (see :mod:`envs.segments`):

    reward = base_reward - info["reward_forward"] + task_term(info, x_t)

``info["reward_task"]`` holds the task term. The context process is configured with
``noise_std``, ``segment_distribution``, ``segment_params`` and the task's context range; the
episode length with gymnasium's ``max_episode_steps`` (default 200). Other keyword arguments go to
the base environment.
"""

import inspect
from typing import Any, Dict, Optional, Tuple

import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from envs.likelihood import (
    REWARD_RESOLUTION,
    log_normal_pdf,
    log_of,
    normal_pdf,
    normal_quadrature,
    uniform_context_grid,
)
from envs.segments import SegmentProcess, check_range

#: the reward terms of the base envs besides the forward reward: functions of the state and action
#: (control and contact costs, survive bonus), reported in ``info``
_BASE_TERMS = ("reward_ctrl", "reward_contact", "reward_survive")


def _base_terms(info: Dict[str, Any]) -> float:
    """The sum of the base env's reward terms of a step other than the forward reward."""
    return sum(float(info[key]) for key in _BASE_TERMS if key in info)


def _check_base_kwargs(task: type, base: type, kwargs: Dict[str, Any]) -> None:
    """Unknown keyword arguments get a ValueError that lists what the task accepts."""
    own = set(inspect.signature(task.__init__).parameters)
    forwarded = set(inspect.signature(base.__init__).parameters) | set(inspect.signature(MujocoEnv.__init__).parameters)
    allowed = (own | forwarded) - {"self", "kwargs", "model_path", "observation_space"}
    unknown = set(kwargs) - allowed
    if unknown:
        raise ValueError(f"{task.__name__}: unknown keyword arguments {sorted(unknown)}; allowed: {sorted(allowed)}")


def _uniform_moments(low: float, high: float, dim: int, noise_std: float) -> Dict[str, Any]:
    """Mean and std of U(low, high) per dimension, with the per-step noise std."""
    return {"mean": np.full(dim, (low + high) / 2), "std": np.full(dim, (high - low) / np.sqrt(12.0)), "noise_std": noise_std}


class _PiecewiseContextMixin:
    """Adds the segment process to a MuJoCo env: draws contexts on reset and step, recomputes the reward."""

    process: SegmentProcess
    #: bounds of the latent context, for wrappers that show it to the agent
    latent_context_space: spaces.Box
    #: mean and std of a segment's context and the per-step noise std (a Gaussian description of
    #: the context process, for the conjugate model of ``sb3_secbad.inference``)
    context_prior: Dict[str, Any]
    #: which context changes count as detectable (``sb3_secbad.inference.effective_segmentation``):
    #: those whose largest per-dimension change exceeds ``threshold`` (around the circle if ``period``)
    #: (velocities and positions: a change of 0.25 or less, 2.5 x the velocity tasks' noise, does
    #: not count; CheetahDir's redraw of the same direction is a change of 0)
    change_spec: Dict[str, Any] = {"threshold": 0.25, "period": None}
    #: whether the task declares :meth:`reward_log_likelihood` (:mod:`envs.likelihood`)
    declares_reward_likelihood: bool = False
    #: cells of :meth:`context_grid` by default
    context_grid_points: int = 200

    #: Gauss-Hermite nodes per context dimension of :meth:`task_moments`
    noise_quadrature_points: int = 41

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        raise NotImplementedError

    def _task_terms(self, info: Dict[str, Any], noisy_contexts: np.ndarray) -> np.ndarray:
        """The task term of the step of ``info`` under each row of ``noisy_contexts`` ``(N, d)``
        (values of ``x_t``), ``(N,)``: this loop over :meth:`_task_term` is the reference; the
        tasks with a reward likelihood vectorise it."""
        return np.array([self._task_term(info, context) for context in noisy_contexts], dtype=np.float64)

    def task_moments(self, info: Dict[str, Any], contexts: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Mean and std of the step's task term given each latent context, the per-step context
        noise integrated out (:func:`~envs.likelihood.normal_quadrature`, a product rule over the
        context's dimensions).

        :param info: the step's info (velocities, position)
        :param contexts: ``(K, d)`` latent contexts
        :return: ``(K,)`` means and ``(K,)`` stds
        """
        contexts = np.asarray(contexts, dtype=np.float64).reshape(len(contexts), -1)
        n_contexts, dim = contexts.shape
        nodes, weights = normal_quadrature(self.noise_quadrature_points)
        offsets = np.stack(np.meshgrid(*([nodes] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
        mass = np.prod(np.stack(np.meshgrid(*([weights] * dim), indexing="ij"), axis=-1).reshape(-1, dim), axis=1)
        noisy = contexts[:, None, :] + np.asarray(self.process.noise_std, dtype=np.float64) * offsets[None]
        values = self._task_terms(info, noisy.reshape(-1, dim)).reshape(n_contexts, -1)
        mean = values @ mass
        variance = np.maximum(((values - mean[:, None]) ** 2) @ mass, 0.0)
        return mean, np.sqrt(variance)

    def gaussian_reward_log_likelihood(
        self, reward: float, info: Dict[str, Any], contexts: np.ndarray, std: Optional[float] = None
    ) -> np.ndarray:
        """The Gaussian reading of :meth:`reward_log_likelihood` (:mod:`envs.likelihood`): the task
        term's density as ``N(mean_c, s^2)`` around its exact conditional mean given each latent
        context (:meth:`task_moments`), with ``s`` its exact conditional std (widened by the reward's
        resolution) or the constant ``std``. What a Gaussian reward model with the exact mean
        function and that precision would make of the step.

        :param reward: the step's reward, as the env returned it
        :param info: the step's info (velocities and reward terms)
        :param contexts: ``(K, d)`` latent contexts
        :param std: the constant std; ``None``: each context's conditional std
        :return: ``(K,)`` float64 log densities
        """
        if not self.declares_reward_likelihood:
            raise NotImplementedError(f"{type(self).__name__} declares no reward likelihood")
        if std is not None and not (np.isfinite(std) and std > 0):
            raise ValueError(f"std: expected a finite float > 0 or None, got {std!r}")
        mean, own = self.task_moments(info, contexts)
        scale = np.hypot(own, REWARD_RESOLUTION) if std is None else float(std)
        return log_normal_pdf(float(reward) - _base_terms(info), mean, scale)

    def context_grid(self, n_points: Optional[int] = None) -> Tuple[np.ndarray, np.ndarray]:
        """A grid of latent contexts covering the context prior and the log prior mass of each
        point (the reward-likelihood contract of :mod:`envs.likelihood`): the choices of a discrete
        context, else the midpoints of ``n_points`` equal cells of the range per dimension.

        :param n_points: cells per dimension (default :attr:`context_grid_points`)
        :return: ``(K, d)`` contexts and ``(K,)`` log prior
        """
        if self._context_choices is not None:
            choices = self._context_choices.reshape(-1, 1)
            return choices.copy(), np.full(choices.shape[0], -np.log(choices.shape[0]))
        space = self.latent_context_space
        dim = space.shape[0]
        return uniform_context_grid(float(space.low[0]), float(space.high[0]), n_points or self.context_grid_points, dim)

    def reward_log_likelihood(self, reward: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """Log density of a step's reward given that step's ``info`` and each latent context, the
        per-step context noise integrated out (the reward-likelihood contract of
        :mod:`envs.likelihood`). The task term is the reward less the base env's control and contact
        costs and survive bonus (``info``'s ``reward_ctrl``, ``reward_contact``, ``reward_survive``);
        the density is that of the task term (the other terms do not depend on the context).

        :param reward: the step's reward, as the env returned it
        :param info: the step's info (velocities and reward terms)
        :param contexts: ``(K, d)`` latent contexts, e.g. from :meth:`context_grid`
        :return: ``(K,)`` float64 log densities
        """
        if not self.declares_reward_likelihood:
            raise NotImplementedError(f"{type(self).__name__} declares no reward likelihood")
        task = float(reward) - _base_terms(info)
        return self._task_log_density(task, info, np.asarray(contexts, dtype=np.float64).reshape(len(contexts), -1))

    def _task_log_density(self, task: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """``(K,)`` log density of the task term given ``info`` and each latent context."""
        raise NotImplementedError

    def reward_given_context(self, info: Dict[str, Any], context: np.ndarray) -> float:
        """The reward the step of ``info`` would have given under the noisy context ``context``
        (``x_t``): the env's own reward computation, for Monte Carlo over the context noise.

        :param info: the step's info (velocities and reward terms)
        :param context: ``(d,)`` a value of ``x_t``
        """
        return _base_terms(info) + float(self._task_term(info, np.asarray(context, dtype=np.float64).reshape(-1)))

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the forward velocity.

        :param info: the info of the step that led to the current state
        """
        return float(info["x_velocity"])

    def _setup(
        self,
        base: type,
        noise_std,
        segment_distribution,
        segment_params,
        kwargs,
        dim=1,
        range_name="",
        context_range=None,
        choices=None,
    ) -> None:
        """Build the context process (uniform on ``context_range`` per dimension, or uniform over
        ``choices``), check the base env's keyword arguments and build the base env."""
        self._context_choices = None if choices is None else np.asarray(choices, dtype=np.float64)
        if choices is not None:
            choices = self._context_choices

            def sample(rng):
                return rng.choice(choices, size=dim)

            low, high = float(choices.min()), float(choices.max())
            moments = {"mean": np.full(dim, choices.mean()), "std": np.full(dim, choices.std())}
        else:
            low, high = check_range(range_name, context_range)

            def sample(rng):
                return rng.uniform(low, high, dim)

            moments = _uniform_moments(low, high, dim, 0.0)
        self.process = SegmentProcess(sample, noise_std, segment_distribution, segment_params)
        self.latent_context_space = spaces.Box(np.float32(low), np.float32(high), (dim,), np.float32)
        self.context_prior = {**moments, "noise_std": self.process.noise_std}
        _check_base_kwargs(type(self), base, kwargs)
        if base is AntEnv:
            kwargs.setdefault("include_cfrc_ext_in_observation", False)
        base.__init__(self, **kwargs)

    @property
    def segment_spec(self) -> Dict[str, Any]:
        """Segment-length distribution, for ``sb3_secbad.inference.hazard_from_spec``."""
        return self.process.segment_spec

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = super().reset(seed=seed, options=options)
        self.process.reset(self.np_random)
        return observation, self.process.write_info(dict(info))

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        self.process.advance(self.np_random)
        task_term = float(self._task_term(info, self.process.context))
        reward = float(reward - info["reward_forward"] + task_term)
        # the base env builds a fresh info dict every step: extend it in place
        info["reward_task"] = task_term
        return observation, reward, bool(terminated), bool(truncated), self.process.write_info(info)


def _noise_with_resolution(noise_std: float) -> float:
    """The context noise std widened by the reward's resolution (a density where the noise is 0)."""
    return float(np.hypot(noise_std, REWARD_RESOLUTION))


def _absolute_error_log_density(error: float, centre: float, contexts: np.ndarray, std: float) -> np.ndarray:
    """``(K,)`` log density of ``|x - centre| = error`` with ``x ~ N(context, std^2)``: the two roots
    ``x = centre +- error``, each with Jacobian 1 (CheetahVel's and CheetahGoal's task terms)."""
    error = max(error, 0.0)
    density = normal_pdf(centre + error, contexts[:, 0], std) + normal_pdf(centre - error, contexts[:, 0], std)
    return log_of(density)


def _planar_terms(info: Dict[str, Any], direction: np.ndarray) -> Tuple[float, float]:
    """Velocity along a unit direction and the magnitude of the perpendicular velocity."""
    velocity = np.array([info["x_velocity"], info["y_velocity"]])
    forward = float(velocity @ direction)
    sideways = float(abs(velocity @ np.array([-direction[1], direction[0]])))
    return forward, sideways


class AntDirEnv(_PiecewiseContextMixin, AntEnv):
    """SeCBAD-AntDir-v0: run in a direction ``theta ~ U[0, 2 pi)`` that changes between segments.

    Context ``x_t = theta + N(0, noise_std^2)`` (radians); with ``d = (cos x_t, sin x_t)`` and the
    torso's planar velocity ``v``: ``v_f = v . d``, ``v_v = |v . d_perp|``, task term
    ``v_f - 0.2 v_v``. Observation: Ant-v5 without contact forces (27 values).

    :param noise_std: per-step noise on the angle
    :param direction_range: range of ``theta``
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    :param context_features: what ``info["context"]`` holds: ``"angle"`` (x_t in radians, the
        paper) or ``"unit_vector"`` (``(cos x_t, sin x_t)``, which does not wrap: as an angle 0.1
        and 6.2 are far apart for a regression or a Gaussian, as vectors they are close).
        ``latent_context`` stays the angle theta either way
    """

    #: directions are angles: 0.1 and 6.2 rad are 0.18 apart; a turn of 0.2 rad (11 degrees, twice
    #: the per-step noise) or less does not count as a change
    change_spec = {"threshold": 0.2, "period": 2.0 * np.pi}
    #: the choices of ``context_features``
    CONTEXT_FEATURES = ("angle", "unit_vector")

    def __init__(
        self,
        noise_std: float = 0.1,
        direction_range: Tuple[float, float] = (0.0, 2.0 * np.pi),
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        context_features: str = "angle",
        **kwargs,
    ):
        if context_features not in self.CONTEXT_FEATURES:
            raise ValueError(f"context_features: expected one of {list(self.CONTEXT_FEATURES)}, got {context_features!r}")
        self.context_features = context_features
        self._setup(AntEnv, noise_std, segment_distribution, segment_params, kwargs, 1, "direction_range", direction_range)
        if context_features == "unit_vector":
            low, high = check_range("direction_range", direction_range)
            # moments of (cos, sin) of theta ~ U(low, high); the angle noise moves each component by
            # at most noise_std to first order (the std given to the conjugate model)
            width = high - low
            mean = np.array([np.sin(high) - np.sin(low), np.cos(low) - np.cos(high)]) / width
            second = 0.5 + np.array([1.0, -1.0]) * (np.sin(2 * high) - np.sin(2 * low)) / (4 * width)
            std = np.sqrt(np.maximum(second - mean**2, 0.0))
            self.context_prior = {"mean": mean, "std": std, "noise_std": np.full(2, self.process.noise_std)}
        utils.EzPickle.__init__(
            self, noise_std, direction_range, segment_distribution, segment_params, context_features, **kwargs
        )

    def _observable(self, info: Dict[str, Any]) -> Dict[str, Any]:
        """``info["context"]`` in the chosen features."""
        if self.context_features == "unit_vector":
            angle = float(info["context"][0])
            info["context"] = np.array([np.cos(angle), np.sin(angle)], dtype=np.float32)
        return info

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        observation, info = super().reset(seed=seed, options=options)
        return observation, self._observable(info)

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        return observation, reward, terminated, truncated, self._observable(info)

    declares_reward_likelihood = True
    #: one-degree cells
    context_grid_points = 360
    #: weight of the sideways speed in the task term
    SIDEWAYS_WEIGHT = 0.2

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        forward, sideways = _planar_terms(info, np.array([np.cos(context[0]), np.sin(context[0])]))
        return forward - self.SIDEWAYS_WEIGHT * sideways

    def _task_terms(self, info: Dict[str, Any], noisy_contexts: np.ndarray) -> np.ndarray:
        cos, sin = np.cos(noisy_contexts[:, 0]), np.sin(noisy_contexts[:, 0])
        vx, vy = float(info["x_velocity"]), float(info["y_velocity"])
        return cos * vx + sin * vy - self.SIDEWAYS_WEIGHT * np.abs(-sin * vx + cos * vy)

    def _task_log_density(self, task: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """With ``v = speed (cos phi, sin phi)`` and ``delta = x_t - phi`` the task term is
        ``speed g(delta)``, ``g(delta) = cos delta - w |sin delta| = A cos(|delta| + alpha)`` with
        ``A = sqrt(1 + w^2)``, ``alpha = atan w``. ``g = y`` has the roots ``|delta| = theta - alpha``
        (for ``y <= 1``) and ``2 pi - theta - alpha`` (for ``y <= -1``), ``theta = arccos(y / A)``,
        each on both sides of ``phi`` and each with ``|dg/d delta| = A sin theta``; the density sums
        the wrapped normal of ``x_t`` at every root over that Jacobian. A torso at rest reveals
        nothing (0 for every context)."""
        speed = float(np.hypot(info["x_velocity"], info["y_velocity"]))
        if speed < 1e-9:
            return np.zeros(contexts.shape[0])
        heading = float(np.arctan2(info["y_velocity"], info["x_velocity"]))
        amplitude, alpha = float(np.hypot(1.0, self.SIDEWAYS_WEIGHT)), float(np.arctan(self.SIDEWAYS_WEIGHT))
        theta = float(np.arccos(np.clip(task / speed / amplitude, -1.0, 1.0)))
        offsets = [theta - alpha] + ([2.0 * np.pi - theta - alpha] if theta >= np.pi - alpha else [])
        roots = np.array([heading + sign * offset for offset in offsets for sign in (1.0, -1.0)])
        std = _noise_with_resolution(self.process.noise_std)
        difference = roots[:, None] - contexts[None, :, 0]
        wrapped = (difference + np.pi) % (2.0 * np.pi) - np.pi
        # the wrapped normal: the nearest copies on the circle (enough for stds up to about 1 rad)
        copies = wrapped[..., None] + 2.0 * np.pi * np.array([-1.0, 0.0, 1.0])
        density = normal_pdf(copies, 0.0, std).sum(axis=(0, 2)) / (speed * amplitude * max(np.sin(theta), 1e-12))
        return log_of(density)

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the heading of the torso's planar velocity in [0, 2 pi).

        :param info: the info of the step that led to the current state
        """
        return float(np.arctan2(info["y_velocity"], info["x_velocity"]) % (2 * np.pi))


class AntVelEnv(_PiecewiseContextMixin, AntEnv):
    """SeCBAD-AntVel-v0: reach a planar target velocity ``v_t = (v_x, v_y)``, each ``U(-3, 3)``.

    Context ``x_t = v_t + N(0, noise_std^2)``; with ``d = x_t / ||x_t||``, ``v_f = v . d`` and
    ``v_v = |v . d_perp|``: task term ``v_f - 0.3 v_v`` if ``v_f < ||x_t||``, else
    ``-v_f + 2 ||x_t|| - 0.3 v_v`` (a peak at the target speed). Observation: Ant-v5 without contact
    forces (27 values).

    :param noise_std: per-step noise on each velocity component
    :param velocity_range: range of each target component
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    """

    def __init__(
        self,
        noise_std: float = 0.2,
        velocity_range: Tuple[float, float] = (-3.0, 3.0),
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        **kwargs,
    ):
        self._setup(AntEnv, noise_std, segment_distribution, segment_params, kwargs, 2, "velocity_range", velocity_range)
        utils.EzPickle.__init__(self, noise_std, velocity_range, segment_distribution, segment_params, **kwargs)

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        speed = float(np.linalg.norm(context))
        direction = context / speed if speed > 0 else np.array([1.0, 0.0])
        forward, sideways = _planar_terms(info, direction)
        if forward < speed:
            return forward - 0.3 * sideways
        return -forward + 2.0 * speed - 0.3 * sideways

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the torso's planar speed.

        :param info: the info of the step that led to the current state
        """
        return float(np.hypot(info["x_velocity"], info["y_velocity"]))


class _CheetahTask(_PiecewiseContextMixin, HalfCheetahEnv):
    """HalfCheetah-v5 with a one-dimensional context."""


class CheetahDirEnv(_CheetahTask):
    """SeCBAD-CheetahDir-v0: run forward or backward, ``dir = +-1`` with probability 1/2 each.

    Task term ``x_t * v_a`` with ``v_a`` the forward velocity; no context noise by default.

    :param noise_std: per-step noise on the direction (default 0)
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    """

    def __init__(
        self,
        noise_std: float = 0.0,
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        **kwargs,
    ):
        self._setup(HalfCheetahEnv, noise_std, segment_distribution, segment_params, kwargs, choices=(-1.0, 1.0))
        utils.EzPickle.__init__(self, noise_std, segment_distribution, segment_params, **kwargs)

    declares_reward_likelihood = True

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        return float(context[0] * info["x_velocity"])

    def _task_terms(self, info: Dict[str, Any], noisy_contexts: np.ndarray) -> np.ndarray:
        return noisy_contexts[:, 0] * float(info["x_velocity"])

    def _task_log_density(self, task: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """``x_t v ~ N(c v, noise_std^2 v^2)``, widened by the reward's resolution."""
        velocity = float(info["x_velocity"])
        std = float(np.hypot(self.process.noise_std * velocity, REWARD_RESOLUTION))
        return log_normal_pdf(task, contexts[:, 0] * velocity, std)


class CheetahVelEnv(_CheetahTask):
    """SeCBAD-CheetahVel-v0: match a target velocity ``v_t ~ U(-5, 5)`` (the paper's appendix range;
    the authors' code used U(0, 3), available through ``velocity_range``).

    Task term ``-|x_t - v_a|``.

    :param noise_std: per-step noise on the target velocity
    :param velocity_range: range of the target velocity
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    """

    def __init__(
        self,
        noise_std: float = 0.1,
        velocity_range: Tuple[float, float] = (-5.0, 5.0),
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        **kwargs,
    ):
        self._setup(
            HalfCheetahEnv, noise_std, segment_distribution, segment_params, kwargs, 1, "velocity_range", velocity_range
        )
        utils.EzPickle.__init__(self, noise_std, velocity_range, segment_distribution, segment_params, **kwargs)

    declares_reward_likelihood = True
    #: cells of 0.025 over the default range (a quarter of the default noise)
    context_grid_points = 400

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        return -abs(float(context[0]) - float(info["x_velocity"]))

    def _task_terms(self, info: Dict[str, Any], noisy_contexts: np.ndarray) -> np.ndarray:
        return -np.abs(noisy_contexts[:, 0] - float(info["x_velocity"]))

    def _task_log_density(self, task: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """``|x_t - v| = -task``: two roots ``x_t = v +- task``."""
        std = _noise_with_resolution(self.process.noise_std)
        return _absolute_error_log_density(-task, float(info["x_velocity"]), contexts, std)


class CheetahGoalEnv(_CheetahTask):
    """SeCBAD-CheetahGoal-v0: reach a goal position ``x_t ~ U(-5, 5)`` on the x axis.

    Task term ``-|x_a - x_t|``, ``x_a`` the torso's x position, which is part of the observation
    (18 values: HalfCheetah-v5 with ``exclude_current_positions_from_observation=False``).

    :param noise_std: per-step noise on the goal position
    :param goal_range: range of the goal position
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    """

    def __init__(
        self,
        noise_std: float = 1.0,
        goal_range: Tuple[float, float] = (-5.0, 5.0),
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        **kwargs,
    ):
        kwargs.setdefault("exclude_current_positions_from_observation", False)
        self._setup(HalfCheetahEnv, noise_std, segment_distribution, segment_params, kwargs, 1, "goal_range", goal_range)
        utils.EzPickle.__init__(self, noise_std, goal_range, segment_distribution, segment_params, **kwargs)

    declares_reward_likelihood = True

    def _task_term(self, info: Dict[str, Any], context: np.ndarray) -> float:
        return -abs(float(info["x_position"]) - float(context[0]))

    def _task_terms(self, info: Dict[str, Any], noisy_contexts: np.ndarray) -> np.ndarray:
        return -np.abs(float(info["x_position"]) - noisy_contexts[:, 0])

    def _task_log_density(self, task: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """``|x_a - x_t| = -task``: two roots ``x_t = x_a +- task``."""
        std = _noise_with_resolution(self.process.noise_std)
        return _absolute_error_log_density(-task, float(info["x_position"]), contexts, std)

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the torso's x position.

        :param info: the info of the step that led to the current state
        """
        return float(info["x_position"])
