"""Pieces of the exact reward likelihoods that the environments declare for the detection bound.

An environment whose reward is a known function of the step's quantities and of the noisy context
``x_t = c + N(0, noise_std^2)`` declares two methods (the *reward-likelihood contract*):

- ``context_grid(n_points=None) -> (contexts, log_prior)``: a grid of latent contexts ``(K, d)``
  covering the context prior, with the log prior mass of each grid cell ``(K,)``;
- ``reward_log_likelihood(reward, info, contexts) -> (K,)``: the log density of the step's reward
  given the quantities in that step's ``info`` (velocities, received rate...; never the context) and
  each latent context, the per-step noise integrated out.

The MuJoCo tasks also give a Gaussian reading of the same quantities,
``gaussian_reward_log_likelihood(reward, info, contexts, std=None)``: a normal density around the
reward's exact conditional mean (the context noise integrated out by :func:`normal_quadrature`),
of the exact conditional std or of a constant ``std``. It is a diagnostic of how precise a
Gaussian reward model must be for the bound's detection, not a bound of its own.

With them ``sb3_secbad.inference.categorical_length_posterior`` runs the exact Bayesian filter over
``(G_t, c)`` that bounds what any detector can find from the rewards. The likelihood uses the
reward function and ``info`` quantities the agent sees only through its observation (the torso
velocity, the received rate): it is privileged, a ceiling and not an agent.
"""

import functools
import math
from typing import Tuple

import numpy as np

#: a reward observed to this resolution: where the reward is a deterministic function of the step
#: (CheetahDir without noise, RTC's contexts clipped at the range's ends) the likelihood of an exact
#: value is a point mass; the contract reads it as N(value, REWARD_RESOLUTION^2), far below the
#: effect of any task's context noise
REWARD_RESOLUTION = 1e-3


def normal_quadrature(n_points: int) -> Tuple[np.ndarray, np.ndarray]:
    """Gauss-Hermite nodes and weights of the standard normal: ``sum w f(x)`` is ``E[f(Z)]``,
    ``Z ~ N(0, 1)``, exactly for polynomials of degree below ``2 n_points``.

    :return: ``(n_points,)`` nodes and ``(n_points,)`` weights (summing to 1), read-only (computed
        once per ``n_points``: the bound's Gaussian reading asks for them at every step)
    """
    if int(n_points) != n_points or n_points < 1:
        raise ValueError(f"n_points: expected an integer >= 1, got {n_points!r}")
    return _normal_quadrature(int(n_points))


@functools.lru_cache(maxsize=None)
def _normal_quadrature(n_points: int) -> Tuple[np.ndarray, np.ndarray]:
    nodes, weights = np.polynomial.hermite_e.hermegauss(n_points)
    weights = weights / weights.sum()
    nodes.flags.writeable = weights.flags.writeable = False
    return nodes, weights


def uniform_context_grid(low: float, high: float, n_points: int, dim: int = 1) -> Tuple[np.ndarray, np.ndarray]:
    """Cell midpoints of ``n_points`` equal cells of ``[low, high]`` per dimension (their product for
    ``dim > 1``), each with the log mass of a uniform prior.

    :return: contexts ``(n_points ** dim, dim)`` and log prior ``(n_points ** dim,)``
    """
    if int(n_points) != n_points or n_points < 1:
        raise ValueError(f"n_points: expected an integer >= 1, got {n_points!r}")
    width = (high - low) / n_points
    axis = low + width * (np.arange(n_points) + 0.5)
    contexts = np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
    return contexts, np.full(contexts.shape[0], -dim * math.log(n_points))


def log_normal_pdf(value: np.ndarray, mean: np.ndarray, std) -> np.ndarray:
    """``log N(value; mean, std^2)``, broadcast."""
    std = np.asarray(std, dtype=np.float64)
    return -0.5 * ((np.asarray(value) - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2.0 * math.pi)


def normal_pdf(value: np.ndarray, mean: np.ndarray, std) -> np.ndarray:
    """``N(value; mean, std^2)``, broadcast."""
    return np.exp(log_normal_pdf(value, mean, std))


def log_of(density: np.ndarray) -> np.ndarray:
    """``log density`` with ``log 0 = -inf`` and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(density)
