"""Exact conjugate model of the observable context, for SeCBAD's training-time segmentation
p(G_t | x_1:t) (paper appendix "Include x in observation probability", "Training Details").

Each segment has its own mean ``mu ~ N(prior_mean, prior_std^2)`` per dimension (independent
dimensions) and ``x_t ~ N(mu, noise_std^2)``. A candidate segment holding ``n`` earlier points with sum
``s`` predicts the next point with

    precision = 1 / prior_std^2 + n / noise_std^2
    mean      = (prior_mean / prior_std^2 + s / noise_std^2) / precision
    x_t       ~ N(mean, 1 / precision + noise_std^2),

the prior predictive being ``n = 0``. The posterior over G_t runs on
:class:`~sb3_secbad.inference.segment_filter.SegmentLengthFilter`, the same recursion code as
every other candidate model.
"""

import math
from typing import Callable, Optional, Tuple, Union

import numpy as np
import torch

from sb3_secbad.inference.hazards import Hazard
from sb3_secbad.inference.segment_filter import SegmentLengthFilter
from sb3_secbad.validation import check_finite_array, check_per_dimension, check_positive_array, check_positive_int

ArrayLike = Union[float, np.ndarray]


class GaussianSegmentModel:
    """Per-slot sufficient statistics (count, sum) of the conjugate Gaussian model, for a batch of
    environments, in the slot layout of :class:`SegmentLengthFilter`.

    :param segment_filter: the filter whose slots this model scores
    :param prior_mean: mean of a segment's context, float or ``(dim,)``
    :param prior_std: std of a segment's context, > 0, float or ``(dim,)``
    :param noise_std: per-step observation noise std, > 0, float or ``(dim,)``
    :param dim: number of context dimensions
    """

    def __init__(
        self,
        segment_filter: SegmentLengthFilter,
        prior_mean: ArrayLike,
        prior_std: ArrayLike,
        noise_std: ArrayLike,
        dim: int,
    ):
        self.filter = segment_filter
        self.dim = check_positive_int("dim", dim)
        options = dict(dtype=segment_filter.dtype, device=segment_filter.device)
        self.prior_mean = torch.as_tensor(check_per_dimension("prior_mean", prior_mean, self.dim), **options)
        self.prior_var = torch.as_tensor(check_positive_array("prior_std", prior_std, self.dim) ** 2, **options)
        self.noise_var = torch.as_tensor(check_positive_array("noise_std", noise_std, self.dim) ** 2, **options)
        shape = (segment_filter.n_envs, segment_filter.capacity)
        self.count = torch.zeros(shape, **options)
        self.total = torch.zeros(shape + (self.dim,), **options)
        # candidate statistics built by log_predictive, reused by the update that follows it
        self._candidates_cache: Optional[Tuple[torch.Tensor, torch.Tensor]] = None

    def _candidates(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """Statistics of the ``C + 1`` candidates before the newest point: fresh segment, then slots."""
        count = torch.cat([torch.zeros_like(self.count[:, :1]), self.count], dim=1)
        total = torch.cat([torch.zeros_like(self.total[:, :1]), self.total], dim=1)
        return count, total

    def log_predictive(self, x: torch.Tensor) -> torch.Tensor:
        """Log predictive density of ``x`` under each candidate.

        :param x: ``(n_envs, dim)`` newest observation
        :return: ``(n_envs, C + 1)``
        """
        count, total = self._candidates_cache = self._candidates()
        precision = 1.0 / self.prior_var + count.unsqueeze(-1) / self.noise_var
        mean = (self.prior_mean / self.prior_var + total / self.noise_var) / precision
        variance = 1.0 / precision + self.noise_var
        residual = x.unsqueeze(1) - mean
        return -0.5 * (torch.log(2.0 * math.pi * variance) + residual**2 / variance).sum(dim=-1)

    def update(self, x: torch.Tensor, keep_index: torch.Tensor) -> None:
        """Add ``x`` to every candidate and keep the slots the filter kept.

        :param x: ``(n_envs, dim)`` the observation just scored
        :param keep_index: what :meth:`SegmentLengthFilter.step` returned
        """
        count, total = self._candidates_cache if self._candidates_cache is not None else self._candidates()
        self._candidates_cache = None
        self.count = torch.gather(count + 1.0, 1, keep_index)
        self.total = torch.gather(total + x.unsqueeze(1), 1, keep_index.unsqueeze(-1).expand(-1, -1, self.dim))

    def step(self, x: torch.Tensor, episode_start: Optional[torch.Tensor] = None) -> None:
        """Score ``x``, update the filter and the statistics.

        :param x: ``(n_envs, dim)`` newest observation
        :param episode_start: bool ``(n_envs,)``, True where ``x`` is an episode's first observation
        """
        x = x.to(self.filter.dtype)
        keep_index = self.filter.step(self.log_predictive(x), episode_start)
        self.update(x, keep_index)


def gaussian_filter_series(
    x: torch.Tensor,
    hazard: Union[float, Hazard, Callable[[np.ndarray], np.ndarray]],
    prior_mean: ArrayLike,
    prior_std: ArrayLike,
    noise_std: ArrayLike,
    max_segment_length: Optional[int] = None,
    top_k: Optional[int] = None,
    episode_start: Optional[torch.Tensor] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Run the conjugate Gaussian segment posterior over a batch of series.

    :param x: ``(T, n_envs, dim)`` observations (dtype and device of the computation)
    :param hazard: segment-length prior
    :param prior_mean: see :class:`GaussianSegmentModel`
    :param prior_std: see :class:`GaussianSegmentModel`
    :param noise_std: see :class:`GaussianSegmentModel`
    :param max_segment_length: cap on the segment length (``None``: none)
    :param top_k: keep only the most probable candidates (``None``: all)
    :param episode_start: ``(T, n_envs)`` bool, True where an episode starts (row 0 always does)
    :return: dense posteriors ``(T, n_envs, L)`` with ``[t - 1, :, g - 1] = p(G_t = g | x_1:t)``,
        ``L = max_segment_length`` or ``T``, and the log evidence ``(T, n_envs)`` since each episode start
    """
    n_steps, n_envs, dim = x.shape
    width = max_segment_length or n_steps
    if max_segment_length is None and top_k is None:
        top_k = n_steps  # a series of T points has at most T candidates: nothing is pruned
    segment_filter = SegmentLengthFilter(n_envs, hazard, max_segment_length, top_k, device=x.device, dtype=x.dtype)
    model = GaussianSegmentModel(segment_filter, prior_mean, prior_std, noise_std, dim)
    posteriors = torch.zeros(n_steps, n_envs, width, dtype=x.dtype, device=x.device)
    log_evidence = torch.zeros(n_steps, n_envs, dtype=x.dtype, device=x.device)
    for t in range(n_steps):
        model.step(x[t], None if episode_start is None else episode_start[t])
        posteriors[t] = segment_filter.dense_posterior(width)
        log_evidence[t] = segment_filter.log_evidence
    return posteriors, log_evidence


def gaussian_segment_posterior(
    x: np.ndarray,
    hazard: Union[float, Hazard, Callable[[np.ndarray], np.ndarray]],
    prior_mean: ArrayLike,
    prior_std: ArrayLike,
    noise_std: ArrayLike,
    max_segment_length: Optional[int] = None,
) -> np.ndarray:
    """Exact posterior ``p(G_t = g | x_1:t)`` of the current segment length for one series.

    Each segment has its own mean ``~ N(prior_mean, prior_std^2)`` per dimension and
    ``x_t ~ N(mean, noise_std^2)``; ``G_t = 1`` on a segment's first step and ``G_1 = 1``.

    :param x: ``(T,)`` or ``(T, D)`` observations (independent dimensions)
    :param hazard: float in (0, 1] (constant hazard), callable ``H(k)`` vectorised over numpy int
        arrays of previous segment lengths ``k >= 1`` with values in (0, 1], or a
        :class:`~sb3_secbad.inference.hazards.Hazard`
    :param prior_mean: float or ``(D,)``
    :param prior_std: float or ``(D,)``, > 0
    :param noise_std: float or ``(D,)``, > 0
    :param max_segment_length: candidates longer than this are dropped and the rest renormalised
    :return: float64 ``P`` of shape ``(T, T)`` (or ``(T, max_segment_length)``) with
        ``P[t - 1, g - 1] = p(G_t = g | x_1:t)`` and zeros where ``g > t``
    """
    series = check_finite_array("x", x, ndim=(1, 2))
    if series.shape[0] == 0:
        raise ValueError("x: expected at least one observation, got shape (0,)")
    if series.ndim == 1:
        series = series[:, None]
    max_segment_length = check_positive_int("max_segment_length", max_segment_length, allow_none=True)
    posteriors, _ = gaussian_filter_series(
        torch.as_tensor(series, dtype=torch.float64).unsqueeze(1),
        hazard,
        prior_mean,
        prior_std,
        noise_std,
        max_segment_length=max_segment_length,
    )
    return posteriors[:, 0].numpy()
