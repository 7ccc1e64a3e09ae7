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

from sb3_secbad.inference.hazards import HazardLike, as_hazard
from sb3_secbad.inference.segment_filter import SegmentLengthFilter, _logsumexp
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

    def _live_slots(self) -> int:
        """How many leading slots may hold a segment: every slot without pruning (``top_k``), else
        the observations absorbed so far (slot ``j`` holds length ``j + 1``), so that the cost of a
        step grows with the episode, not with ``max_segment_length``."""
        if self.filter.top_k is not None:
            return self.filter.capacity
        return min(self.filter.longest_possible, self.filter.capacity)

    def _candidates(self, live: int) -> torch.Tensor:
        fresh = torch.zeros_like(self.log_likelihood_sum[:, :1])
        return torch.cat([fresh, self.log_likelihood_sum[:, :live]], dim=1)

    def log_predictive(self, log_likelihood: torch.Tensor) -> torch.Tensor:
        """
        :param log_likelihood: ``(n_envs, K)`` log p(obs_t | hypothesis k)
        :return: ``(n_envs, C + 1)`` log predictive of obs_t under each candidate (-inf for slots
            that cannot hold a segment yet)
        """
        live = self._live_slots()
        log_belief = self.log_prior + self._candidates(live)
        # the guarded logsumexp: a fine grid holds many hypotheses whose exp() underflows, which
        # makes the native one 5x slower (measured at 10,000 hypotheses)
        log_predictive = _logsumexp(log_belief + log_likelihood.unsqueeze(1), dim=-1) - _logsumexp(log_belief, dim=-1)
        # a candidate whose own data rule out every hypothesis has predictive 0 (not -inf - -inf = NaN)
        log_predictive = torch.nan_to_num(log_predictive, nan=-torch.inf)
        empty = log_predictive.new_full((log_predictive.shape[0], self.filter.capacity - live), -torch.inf)
        return torch.cat([log_predictive, empty], dim=1)

    def step(self, log_likelihood: torch.Tensor, episode_start: Optional[torch.Tensor] = None) -> None:
        """Score the observation, update the filter and every candidate's evidence.

        :param log_likelihood: ``(n_envs, K)`` log p(obs_t | hypothesis k); zeros for a step that
            carries no information (an episode's first step before any reward)
        :param episode_start: bool ``(n_envs,)``
        """
        log_likelihood = log_likelihood.to(self.filter.dtype)
        live = self._live_slots()
        keep_index = self.filter.step(self.log_predictive(log_likelihood), episode_start)
        if self.filter.top_k is None:
            # without pruning slot j always holds length j + 1: new slot j is candidate j
            candidates = self._candidates(live) + log_likelihood.unsqueeze(1)
            grown = min(live + 1, self.filter.capacity)
            self.log_likelihood_sum[:, :grown] = candidates[:, :grown]
        else:
            self.absorb(log_likelihood, keep_index)

    def absorb(self, log_likelihood: torch.Tensor, keep_index: torch.Tensor) -> None:
        """Add the observation to every candidate's evidence and keep the candidates the filter
        kept, for a filter stepped elsewhere (the online estimator's, whose scores may be this
        model's :meth:`log_predictive` and whose slots this model follows).

        :param log_likelihood: ``(n_envs, K)`` log p(obs_t | hypothesis k), as scored
        :param keep_index: ``(n_envs, C)`` the filter's step's candidate of each new slot (0: the new segment)
        """
        candidates = self._candidates(self.filter.capacity) + log_likelihood.to(self.filter.dtype).unsqueeze(1)
        index = keep_index.unsqueeze(-1).expand(-1, -1, self.n_hypotheses)
        self.log_likelihood_sum = torch.gather(candidates, 1, index)

    def restart(self, mask: torch.Tensor) -> None:
        """Forget the evidence of the masked envs (their filter restarted).

        :param mask: bool ``(n_envs,)``
        """
        self.log_likelihood_sum = torch.where(mask.view(-1, 1, 1), 0.0, self.log_likelihood_sum)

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


def _categorical_filter(
    log_likelihood: np.ndarray,
    hazard: HazardLike,
    log_prior: Optional[np.ndarray],
    max_segment_length: Optional[int],
) -> Tuple[np.ndarray, SegmentLengthFilter, CategoricalSegmentModel]:
    """The checked ``(T, K)`` log likelihood and an exact one-env filter with its model (every
    candidate kept: ``T`` slots, or ``max_segment_length``)."""
    values = _check_log_likelihood(log_likelihood)
    n_steps, n_hypotheses = values.shape
    prior = _check_log_prior(log_prior, n_hypotheses)
    max_segment_length = check_positive_int("max_segment_length", max_segment_length, allow_none=True)
    top_k = None
    if max_segment_length is None:
        # no segment of T steps is longer than T: a cap of T changes nothing and keeps slot j at
        # length j + 1 (the cheap layout), unless H(T) = 0 forbids that cap (a minimum length above
        # T); then T unpruned top-k slots
        log_hazard, _ = as_hazard(hazard).log_tables(n_steps)
        max_segment_length, top_k = (n_steps, None) if np.isfinite(log_hazard[-1]) else (None, n_steps)
    segment_filter = SegmentLengthFilter(1, hazard, max_segment_length, top_k, dtype=torch.float64)
    return values, segment_filter, CategoricalSegmentModel(segment_filter, torch.as_tensor(prior))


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
    values, segment_filter, model = _categorical_filter(log_likelihood, hazard, log_prior, max_segment_length)
    n_steps, n_hypotheses = values.shape
    width = max_segment_length or n_steps
    lengths, beliefs = np.zeros((n_steps, width)), np.zeros((n_steps, n_hypotheses))
    observations = torch.as_tensor(values).unsqueeze(1)
    for t in range(n_steps):
        model.step(observations[t])
        lengths[t] = segment_filter.as_numpy(width)[0]
        beliefs[t] = model.belief()[0].numpy()
    return lengths, beliefs


def categorical_length_posterior(
    log_likelihood: np.ndarray,
    hazard: HazardLike,
    log_prior: Optional[np.ndarray] = None,
    max_segment_length: Optional[int] = None,
) -> np.ndarray:
    """The segment-length posterior of :func:`categorical_segment_posterior` without its beliefs (for
    large ``K``: a fine grid of a continuous context, the detection bound of ``evaluate.py
    --detection-bound``); ``G*_t`` is its row-wise argmax + 1.

    :param log_likelihood: ``(T, K)``, ``[t - 1, k] = log p(obs_t | c = k)``
    :param hazard: segment-length prior
    :param log_prior: ``(K,)`` log prior of a segment's context (default uniform)
    :param max_segment_length: cap on the segment length (``None``: none)
    :return: ``(T, L)`` with ``[t - 1, g - 1] = p(G_t = g | data_1:t)``, ``L = max_segment_length`` or ``T``
    """
    values, segment_filter, model = _categorical_filter(log_likelihood, hazard, log_prior, max_segment_length)
    width = max_segment_length or values.shape[0]
    observations = torch.as_tensor(values).unsqueeze(1)
    posterior = np.zeros((values.shape[0], width))
    for t in range(values.shape[0]):
        model.step(observations[t])
        posterior[t] = segment_filter.as_numpy(width)[0]
    return posterior


def episode_belief(log_likelihood: np.ndarray, log_prior: Optional[np.ndarray] = None) -> np.ndarray:
    """ "Vanilla" belief that ignores segments: one context for the whole episode.

    :param log_likelihood: ``(T, K)``, ``[t - 1, k] = log p(obs_t | c = k)``
    :param log_prior: ``(K,)`` log prior (default uniform)
    :return: ``(T, K)`` with ``[t - 1] = p(c | obs_1:t)``
    """
    values = _check_log_likelihood(log_likelihood)
    log_belief = _check_log_prior(log_prior, values.shape[1]) + np.cumsum(values, axis=0)
    return torch.softmax(torch.as_tensor(log_belief), dim=1).numpy()
