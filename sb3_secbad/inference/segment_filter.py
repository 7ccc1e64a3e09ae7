"""Batched online posterior over the current segment length G_t (paper §3.1.2, Eq. 5-7), in log space.

For every environment the filter keeps ``C`` candidate *slots*; slot ``j`` holds a segment length
``lengths[:, j]`` (0 for an empty slot) and its log posterior. Slots are ordered by increasing length.
One step takes the log predictive likelihood of the newest observation under each of the ``C + 1``
candidates of that step, laid out as

- column 0: the new-segment candidate ``G_t = 1``, scored under the prior predictive;
- column ``j + 1``: slot ``j`` grown by one step, ``G_t = lengths[:, j] + 1``, scored under the
  predictive given the ``G_t - 1`` earlier observations of its own segment

(:meth:`SegmentLengthFilter.candidate_lengths` gives these lengths), and computes

    p(G_t = 1, data_1:t)     = sum_k p(G_{t-1} = k, data_1:t-1) H(k)       * p(obs_t | new segment)
    p(G_t = k + 1, data_1:t) =       p(G_{t-1} = k, data_1:t-1) (1 - H(k)) * p(obs_t | its k points)

then normalises. This is SeCBAD's filter (the new-segment branch is scored under the prior, not
Adams & MacKay's one-step-ahead form). Candidates longer than ``max_segment_length`` are dropped
(their mass is removed and the rest renormalised, which is the exact posterior of the paths that
never exceed the cap); with ``top_k`` only the most probable ``top_k`` candidates are kept, so the
per-step cost is ``O(n_envs * C)`` whatever the segment or episode length.

A model that scores candidates (a conjugate Gaussian, the VAE belief) keeps per-slot statistics in
the same layout: it builds ``C + 1`` candidate statistics (fresh prior first, then every slot
updated) and gathers them with the ``keep_index`` that :meth:`SegmentLengthFilter.step` returns.

An environment's first observation is certainly a segment start (``G = 1``): pass
``episode_start`` to :meth:`step`, or call :meth:`reset` before the step.
"""

from typing import Optional, Tuple, Union

import numpy as np
import torch

from sb3_secbad.inference.hazards import HazardLike, as_hazard
from sb3_secbad.validation import check_positive_int


class SegmentLengthFilter:
    """Online log posterior over the current segment length for ``n_envs`` environments at once.

    :param n_envs: number of environments
    :param hazard: segment-length prior (float, callable ``H(k)``, spec mapping or :class:`Hazard`)
    :param max_segment_length: candidates longer than this are dropped; ``None``: no cap
    :param top_k: keep only the ``top_k`` most probable candidates; ``None``: keep all
        (then ``max_segment_length`` is required, and is the number of slots)
    :param device: torch device
    :param dtype: floating dtype of the log probabilities
    """

    def __init__(
        self,
        n_envs: int,
        hazard: HazardLike,
        max_segment_length: Optional[int] = None,
        top_k: Optional[int] = None,
        device: Union[torch.device, str] = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        self.n_envs = check_positive_int("n_envs", n_envs)
        self.hazard = as_hazard(hazard)
        self.max_segment_length = check_positive_int("max_segment_length", max_segment_length, allow_none=True)
        self.top_k = check_positive_int("top_k", top_k, allow_none=True)
        if self.max_segment_length is None and self.top_k is None:
            raise ValueError(
                "max_segment_length, top_k: expected at least one of them (the number of candidate slots), got None for both"
            )
        if not dtype.is_floating_point:
            raise ValueError(f"dtype: expected a floating torch dtype, got {dtype}")
        self.capacity = min(c for c in (self.max_segment_length, self.top_k) if c is not None)
        self.device = torch.device(device)
        self.dtype = dtype
        self._table_size = 0
        # per env, the observations absorbed since its episode started: a bound on its candidate
        # lengths kept on the host (no device sync per step), reset with the episode, so the dense
        # width and the hazard tables never grow with the number of steps of a training run
        self._episode_steps = np.zeros(self.n_envs, dtype=np.int64)
        if self.max_segment_length is not None:
            self._build_tables(self.max_segment_length)
            if not torch.isfinite(self._log_hazard[-1]):
                raise ValueError(
                    f"max_segment_length: expected a cap at which the hazard is > 0 (else all mass is dropped), "
                    f"got {self.max_segment_length} with H({self.max_segment_length}) = 0"
                )
        else:
            self._build_tables(max(64, self.capacity))
        shape = (self.n_envs, self.capacity)
        # slot j of the exact filter always holds length j + 1; the top-k filter stores its lengths
        self._slot_lengths = torch.arange(1, self.capacity + 1, device=self.device).expand(shape)
        self._raw_lengths = self._slot_lengths.clone() if self.top_k is not None else self._slot_lengths
        self._keep_all = torch.arange(self.capacity, device=self.device).expand(shape)
        self._columns = torch.arange(self.capacity, device=self.device)
        self.log_posterior = torch.full(shape, -torch.inf, dtype=dtype, device=self.device)
        self.log_evidence = torch.zeros(self.n_envs, dtype=dtype, device=self.device)
        self._pending_start = torch.ones(self.n_envs, dtype=torch.bool, device=self.device)
        self.reset()

    def _build_tables(self, size: int) -> None:
        log_h, log_1mh = self.hazard.log_tables(size)
        if self.max_segment_length is not None:
            # truncation: a segment of the maximum length cannot grow
            log_1mh[self.max_segment_length - 1 :] = -np.inf
        self._log_hazard = torch.as_tensor(log_h, dtype=self.dtype, device=self.device)
        self._log_survive = torch.as_tensor(log_1mh, dtype=self.dtype, device=self.device)
        self._table_size = size

    @property
    def longest_possible(self) -> int:
        """An upper bound on every candidate length: the longest episode in progress (at most
        ``max_segment_length``), 1 before any step."""
        longest = max(1, int(self._episode_steps.max()))
        return longest if self.max_segment_length is None else min(longest, self.max_segment_length)

    @property
    def lengths(self) -> torch.Tensor:
        """``(n_envs, C)`` segment length held by each slot, 0 for an empty slot."""
        return self._raw_lengths * (self.log_posterior > -torch.inf)

    def reset(self, mask: Optional[torch.Tensor] = None, pending: bool = True) -> None:
        """Restart environments: their posterior becomes ``G = 1`` with probability 1 and their
        evidence 0.

        :param mask: bool tensor ``(n_envs,)`` of environments to reset; ``None``: all
        :param pending: True: the next observation is the episode's first (``G = 1`` then);
            False: the episode's first step has just been absorbed and carried no information (the
            next observation may continue its segment)
        """
        mask = self._check_mask("mask", mask, default=True)
        self._episode_steps[mask.cpu().numpy()] = 0 if pending else 1
        if pending:
            self._pending_start |= mask
        else:
            self._pending_start &= ~mask
        fresh = torch.where(self._columns == 0, 0.0, -torch.inf).to(self.dtype)
        self.log_posterior = torch.where(mask.unsqueeze(1), fresh, self.log_posterior)
        if self.top_k is not None:
            self._raw_lengths = torch.where(mask.unsqueeze(1), self._slot_lengths, self._raw_lengths)
        self.log_evidence = torch.where(mask, torch.zeros_like(self.log_evidence), self.log_evidence)

    def candidate_lengths(self) -> torch.Tensor:
        """Segment lengths of the ``C + 1`` candidates of the next step (0 marks an empty candidate).

        :return: long tensor ``(n_envs, C + 1)``: column 0 is 1, column ``j + 1`` is slot ``j`` grown
        """
        lengths = self.lengths
        grown = lengths + (lengths > 0)
        return torch.cat([torch.ones_like(grown[:, :1]), grown], dim=1)

    def slot_log_hazards(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """The prior's log probability that each slot's segment ends before the next observation,
        and that it grows: ``log H(k)`` and ``log (1 - H(k))`` for the slot lengths ``k``
        (``(n_envs, C)`` each, or ``(C,)`` for the exact filter, whose slots hold fixed lengths)."""
        if self.top_k is None:
            return self._log_hazard[: self.capacity], self._log_survive[: self.capacity]
        index = (self._raw_lengths - 1).clamp_(0, self._table_size - 1)
        log_hazard = torch.gather(self._log_hazard.expand(self.n_envs, -1), 1, index)
        return log_hazard, torch.gather(self._log_survive.expand(self.n_envs, -1), 1, index)

    def step(
        self,
        log_likelihood: torch.Tensor,
        episode_start: Optional[torch.Tensor] = None,
        slot_log_hazards: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
    ) -> torch.Tensor:
        """Absorb one observation per environment.

        :param log_likelihood: ``(n_envs, C + 1)`` log predictive likelihood of the newest observation
            under each candidate (layout in the module docstring); values of empty candidates are
            ignored but must not be NaN or +inf. Where every candidate scores -inf, the posterior
            restarts at ``G_t = 1`` (probability 1) and the log evidence becomes -inf
        :param episode_start: bool ``(n_envs,)``, True where this observation is an episode's first
        :param slot_log_hazards: ``(log_change, log_grow)``, ``(n_envs, C)`` each: this step's log
            weights of ending and of growing each slot's segment, in place of the prior's
            :meth:`slot_log_hazards` (they need not sum to one: a change-point model that splits
            each slot's mass by its own evidence passes them here; see
            :class:`~sb3_secbad.belief.OnlineBeliefEstimator`). Call this step's own
            :meth:`slot_log_hazards` first: they are the prior's for the slots as they are now
        :return: ``keep_index``, long ``(n_envs, C)``: the candidate column each new slot came from
        """
        expected = (self.n_envs, self.capacity + 1)
        if not isinstance(log_likelihood, torch.Tensor) or tuple(log_likelihood.shape) != expected:
            shape = tuple(log_likelihood.shape) if isinstance(log_likelihood, torch.Tensor) else type(log_likelihood)
            raise ValueError(f"log_likelihood: expected a tensor of shape {expected}, got {shape}")
        starts = self._start_step(episode_start)
        if slot_log_hazards is None:
            log_hazard, log_survive = self.slot_log_hazards()
        else:
            log_hazard, log_survive = slot_log_hazards
            for name, value in (("slot_log_hazards[0]", log_hazard), ("slot_log_hazards[1]", log_survive)):
                if tuple(value.shape) != (self.n_envs, self.capacity):
                    raise ValueError(
                        f"{name}: expected a tensor of shape {(self.n_envs, self.capacity)}, got {tuple(value.shape)}"
                    )
            log_hazard, log_survive = log_hazard.to(self.dtype), log_survive.to(self.dtype)

        log_change = _logsumexp(self.log_posterior + log_hazard, dim=1, keepdim=True)
        log_joint = torch.cat([log_change, self.log_posterior + log_survive], dim=1) + log_likelihood.to(self.dtype)
        if bool(starts.any()):
            # an episode start is a certain change point: all prior mass on the new-segment candidate
            log_joint[starts, 1:] = -torch.inf
            log_joint[starts, 0] = log_likelihood[starts, 0].to(self.dtype)
        impossible = ~torch.isfinite(log_joint.amax(dim=1))
        if bool(impossible.any()):
            # no candidate explains the observation (every score -inf): rather than a NaN posterior
            # for good, the new-segment candidate takes all the mass; the evidence becomes -inf
            log_joint[impossible] = -torch.inf
            log_joint[impossible, 0] = 0.0

        if self.top_k is None:
            # slot j holds length j + 1, so only the last column can exceed the cap
            keep_index = self._keep_all
            log_joint = log_joint[:, : self.capacity]
        else:
            # one candidate arrives per step, so one leaves: the least probable, order kept
            dropped = log_joint.argmin(dim=1, keepdim=True)
            keep_index = self._columns + (self._columns >= dropped)
            log_joint = torch.gather(log_joint, 1, keep_index)
            grown = torch.cat([torch.ones_like(self._raw_lengths[:, :1]), self._raw_lengths + 1], dim=1)
            self._raw_lengths = torch.gather(grown, 1, keep_index)
        log_norm = _logsumexp(log_joint, dim=1)
        self.log_posterior = log_joint - log_norm.unsqueeze(1)
        log_norm = torch.where(impossible, -torch.inf, log_norm)
        self.log_evidence = torch.where(starts, torch.zeros_like(self.log_evidence), self.log_evidence) + log_norm
        return keep_index

    def step_given(self, change: torch.Tensor, episode_start: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Absorb one observation whose segmentation is given (the ``oracle`` and ``episode``
        sources): the same result as :meth:`step` with a log likelihood of 0 for the candidate the
        segmentation picks and -inf for the other, in a few operations instead of the general step's
        thirty. Needs a one-slot filter (``top_k=1``), the only one such a source uses.

        :param change: bool ``(n_envs,)``, True where this observation starts a new segment
        :param episode_start: bool ``(n_envs,)``, True where this observation is an episode's first
        :return: ``keep_index``, long ``(n_envs, 1)``: 0 where the new segment was kept, 1 where the
            slot grew
        """
        if self.capacity != 1:
            raise ValueError(f"step_given: expected a one-slot filter (top_k=1), this one has {self.capacity} slots")
        change = self._check_mask("change", change, default=False)
        starts = self._start_step(episode_start)
        new = (change | starts).unsqueeze(1)
        index = (self._raw_lengths - 1).clamp(0, self._table_size - 1)
        # the one candidate the segmentation allows: the prior of a change or of growing the slot
        log_prior = self.log_posterior + torch.where(new, self._log_hazard[index], self._log_survive[index])
        log_prior = torch.where(starts.unsqueeze(1), 0.0, log_prior)  # an episode start is certain
        # no candidate explains the observation (-inf): the new segment takes the mass, as in step
        keep_index = torch.where(new | ~torch.isfinite(log_prior), 0, 1)
        self._raw_lengths = torch.where(keep_index == 0, 1, self._raw_lengths + 1)
        self.log_posterior = torch.zeros_like(self.log_posterior)
        base = torch.where(starts, torch.zeros_like(self.log_evidence), self.log_evidence)
        self.log_evidence = base + log_prior.squeeze(1).to(self.dtype)
        return keep_index

    def _start_step(self, episode_start: Optional[torch.Tensor]) -> torch.Tensor:
        """The bookkeeping of a step before its posterior update: the episode starts (flagged or
        pending from :meth:`reset`), the steps per episode, the hazard tables grown to them."""
        starts = self._check_mask("episode_start", episode_start, default=False) | self._pending_start
        self._pending_start = torch.zeros_like(self._pending_start)
        self._episode_steps += 1
        self._episode_steps[starts.cpu().numpy()] = 1
        if self.max_segment_length is None and self.longest_possible > self._table_size:
            self._build_tables(2 * self.longest_possible)
        return starts

    def _check_mask(self, name: str, mask: Optional[torch.Tensor], default: bool) -> torch.Tensor:
        if mask is None:
            return torch.full((self.n_envs,), default, dtype=torch.bool, device=self.device)
        mask = torch.as_tensor(mask, device=self.device)
        if mask.shape != (self.n_envs,):
            raise ValueError(f"{name}: expected a bool tensor of shape ({self.n_envs},), got shape {tuple(mask.shape)}")
        return mask.to(torch.bool)

    @property
    def posterior(self) -> torch.Tensor:
        """``(n_envs, C)`` posterior probabilities of the slots (see :attr:`lengths`)."""
        return self.log_posterior.exp()

    def map_length(self) -> torch.Tensor:
        """``(n_envs,)`` most probable segment length G*_t."""
        return torch.gather(self.lengths, 1, self.log_posterior.argmax(dim=1, keepdim=True)).squeeze(1)

    def entropy(self) -> torch.Tensor:
        """``(n_envs,)`` entropy (nats) of p(G_t | data_1:t)."""
        p = self.posterior
        return -(p * torch.where(p > 0, self.log_posterior, torch.zeros_like(self.log_posterior))).sum(dim=1)

    def sample_length(self, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """``(n_envs,)`` segment lengths drawn from the posterior.

        :param generator: torch generator for reproducible draws
        """
        slot = torch.multinomial(self.posterior.float(), 1, generator=generator)
        return torch.gather(self.lengths, 1, slot).squeeze(1)

    def dense_posterior(self, max_length: Optional[int] = None) -> torch.Tensor:
        """Posterior as a dense table ``P[:, g - 1] = p(G_t = g | data)``, ``g = 1..max_length``.

        :param max_length: number of columns (default: ``max_segment_length``, else :attr:`longest_possible`)
        :return: ``(n_envs, max_length)`` tensor
        """
        if max_length is None:
            max_length = self.max_segment_length or self.longest_possible
        max_length = check_positive_int("max_length", max_length)
        dense = torch.zeros(self.n_envs, max(max_length, self.longest_possible) + 1, dtype=self.dtype, device=self.device)
        dense.scatter_add_(1, self.lengths, self.posterior)
        return dense[:, 1 : max_length + 1]

    def as_numpy(self, max_length: Optional[int] = None) -> np.ndarray:
        """:meth:`dense_posterior` as a float64 numpy array."""
        return self.dense_posterior(max_length).detach().cpu().double().numpy()


def _logsumexp(values: torch.Tensor, dim: int, keepdim: bool = False) -> torch.Tensor:
    """``torch.logsumexp`` that never feeds exp() arguments below the normal float range.

    CPU exp() is 20-200x slower on -inf and on arguments that underflow (measured here), and a
    posterior is mostly such values. Terms more than ``_EXP_FLOOR`` below the row maximum are raised
    to it: a relative error below ``C * exp(-80)`` (1e-32 for C = 1000), far under float64 rounding.
    Rows that are all -inf stay -inf. Up to :data:`_NATIVE_WIDTH` terms the native
    ``torch.logsumexp`` is used: on so few terms its one call is cheaper than the guard's ten.
    """
    if values.shape[dim] <= _NATIVE_WIDTH:
        return torch.logsumexp(values, dim=dim, keepdim=keepdim)
    peak = values.amax(dim=dim, keepdim=True)
    safe_peak = torch.where(torch.isfinite(peak), peak, torch.zeros_like(peak))
    total = (values - safe_peak).clamp_(min=-_EXP_FLOOR).exp_().sum(dim=dim, keepdim=True)
    result = peak + total.log_()
    return result if keepdim else result.squeeze(dim)


_EXP_FLOOR = 80.0
#: the widest rows summed by ``torch.logsumexp`` itself (2x faster on (8, 33), 2x slower on
#: (8, 201) rows spread over 100 nats, measured on one CPU thread)
_NATIVE_WIDTH = 64
