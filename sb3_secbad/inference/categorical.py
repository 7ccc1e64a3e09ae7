"""Exact joint posterior over the segment length and a context with finitely many values.

When the context takes one of ``K`` values with known likelihoods (the grid world's goal cell), the
belief is exact: each candidate segment holds the log likelihood of its own observations under
every hypothesis, its belief is ``softmax(log_prior + that sum)``, and its predictive is

    p(obs_t | candidate) = sum_k belief_k * p(obs_t | k),

the new-segment candidate using the prior. The joint posterior is
``p(G_t = g, c = k | data) = p(G_t = g | data) * belief_g(k)``, and the marginal belief over ``c`` is
the mixture of paper Eq. 8, exact here. The recursion over G_t is
:class:`~sb3_secbad.inference.segment_filter.SegmentLengthFilter`.
"""

from typing import Optional, Tuple

import numpy as np
import torch

from sb3_secbad.inference.hazards import HazardLike
from sb3_secbad.inference.segment_filter import SegmentLengthFilter
from sb3_secbad.validation import check_positive_int


class CategoricalSegmentModel:
    """Per-slot log likelihood of each of ``K`` context hypotheses, for a batch of environments.

    :param segment_filter: the filter whose slots this model scores
    :param log_prior: ``(K,)`` log prior of the hypotheses (normalised here)
    """

    def __init__(self, segment_filter: SegmentLengthFilter, log_prior: torch.Tensor):
        self.filter = segment_filter
        log_prior = torch.as_tensor(log_prior, dtype=segment_filter.dtype, device=segment_filter.device)
        if log_prior.ndim != 1 or log_prior.shape[0] < 1:
            raise ValueError(f"log_prior: expected a (K,) tensor, got shape {tuple(log_prior.shape)}")
        self.log_prior = log_prior - torch.logsumexp(log_prior, dim=0)
        self.n_hypotheses = log_prior.shape[0]
        shape = (segment_filter.n_envs, segment_filter.capacity, self.n_hypotheses)
        self.log_likelihood_sum = torch.zeros(shape, dtype=segment_filter.dtype, device=segment_filter.device)

    def _candidates(self) -> torch.Tensor:
        fresh = torch.zeros_like(self.log_likelihood_sum[:, :1])
        return torch.cat([fresh, self.log_likelihood_sum], dim=1)

    def log_predictive(self, log_likelihood: torch.Tensor) -> torch.Tensor:
        """
        :param log_likelihood: ``(n_envs, K)`` log p(obs_t | hypothesis k)
        :return: ``(n_envs, C + 1)`` log predictive of obs_t under each candidate
        """
        log_belief = self.log_prior + self._candidates()
        log_predictive = torch.logsumexp(log_belief + log_likelihood.unsqueeze(1), dim=-1) - torch.logsumexp(
            log_belief, dim=-1
        )
        # a candidate whose own data rule out every hypothesis has predictive 0 (not -inf - -inf = NaN)
        return torch.nan_to_num(log_predictive, nan=-torch.inf)

    def step(self, log_likelihood: torch.Tensor, episode_start: Optional[torch.Tensor] = None) -> None:
        """Score the observation, update the filter and every candidate's evidence.

        :param log_likelihood: ``(n_envs, K)`` log p(obs_t | hypothesis k); zeros for a step that
            carries no information (an episode's first step before any reward)
        :param episode_start: bool ``(n_envs,)``
        """
        log_likelihood = log_likelihood.to(self.filter.dtype)
        keep_index = self.filter.step(self.log_predictive(log_likelihood), episode_start)
        candidates = self._candidates() + log_likelihood.unsqueeze(1)
        index = keep_index.unsqueeze(-1).expand(-1, -1, self.n_hypotheses)
        self.log_likelihood_sum = torch.gather(candidates, 1, index)

    def slot_beliefs(self) -> torch.Tensor:
        """``(n_envs, C, K)`` belief over the hypotheses for each slot's segment."""
        return torch.softmax(self.log_prior + self.log_likelihood_sum, dim=-1)

    def belief(self) -> torch.Tensor:
        """``(n_envs, K)`` marginal belief ``sum_g p(G_t = g | data) belief_g`` (Eq. 8)."""
        return (self.filter.posterior.unsqueeze(-1) * self.slot_beliefs()).sum(dim=1)

    def map_belief(self) -> torch.Tensor:
        """``(n_envs, K)`` belief of the most probable segment length (the paper's evaluation choice)."""
        slot = self.filter.log_posterior.argmax(dim=1)
        return self.slot_beliefs()[torch.arange(self.filter.n_envs, device=slot.device), slot]


def _check_log_likelihood(log_likelihood: np.ndarray) -> np.ndarray:
    values = np.asarray(log_likelihood, dtype=np.float64)
    if values.ndim != 2 or values.shape[0] == 0 or values.shape[1] == 0:
        raise ValueError(f"log_likelihood: expected a (T, K) array, got shape {values.shape}")
    if np.isnan(values).any() or (values == np.inf).any():
        raise ValueError("log_likelihood: expected values that are finite or -inf, got NaN or +inf")
    if (values == -np.inf).all(axis=1).any():
        row = int(np.flatnonzero((values == -np.inf).all(axis=1))[0])
        raise ValueError(f"log_likelihood: row {row} is -inf for every hypothesis (an impossible observation)")
    return values


def _check_log_prior(log_prior: Optional[np.ndarray], size: int) -> np.ndarray:
    if log_prior is None:
        return np.zeros(size)
    values = np.asarray(log_prior, dtype=np.float64)
    if values.shape != (size,) or np.isnan(values).any() or (values == np.inf).any():
        raise ValueError(f"log_prior: expected a ({size},) array of finite or -inf values, got {log_prior!r}")
    return values


def categorical_segment_posterior(
    log_likelihood: np.ndarray,
    hazard: HazardLike,
    log_prior: Optional[np.ndarray] = None,
    max_segment_length: Optional[int] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Exact ``p(G_t | data_1:t)`` and belief ``p(c_t | data_1:t)`` for a context with ``K`` values.

    :param log_likelihood: ``(T, K)``, ``[t - 1, k] = log p(obs_t | c = k)``
    :param hazard: segment-length prior
    :param log_prior: ``(K,)`` log prior of a segment's context (default uniform)
    :param max_segment_length: cap on the segment length (``None``: none)
    :return: ``(T, L)`` segment-length posterior (``L = max_segment_length`` or ``T``) and ``(T, K)`` belief
    """
    values = _check_log_likelihood(log_likelihood)
    n_steps, n_hypotheses = values.shape
    prior = _check_log_prior(log_prior, n_hypotheses)
    max_segment_length = check_positive_int("max_segment_length", max_segment_length, allow_none=True)
    width = max_segment_length or n_steps
    top_k = n_steps if max_segment_length is None else None
    segment_filter = SegmentLengthFilter(1, hazard, max_segment_length, top_k, dtype=torch.float64)
    model = CategoricalSegmentModel(segment_filter, torch.as_tensor(prior))
    lengths, beliefs = np.zeros((n_steps, width)), np.zeros((n_steps, n_hypotheses))
    observations = torch.as_tensor(values).unsqueeze(1)
    for t in range(n_steps):
        model.step(observations[t])
        lengths[t] = segment_filter.as_numpy(width)[0]
        beliefs[t] = model.belief()[0].numpy()
    return lengths, beliefs


def episode_belief(log_likelihood: np.ndarray, log_prior: Optional[np.ndarray] = None) -> np.ndarray:
    """ "Vanilla" belief that ignores segments: one context for the whole episode.

    :param log_likelihood: ``(T, K)``, ``[t - 1, k] = log p(obs_t | c = k)``
    :param log_prior: ``(K,)`` log prior (default uniform)
    :return: ``(T, K)`` with ``[t - 1] = p(c | obs_1:t)``
    """
    values = _check_log_likelihood(log_likelihood)
    log_belief = _check_log_prior(log_prior, values.shape[1]) + np.cumsum(values, axis=0)
    return torch.softmax(torch.as_tensor(log_belief), dim=1).numpy()
