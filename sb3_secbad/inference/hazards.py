"""Segment-length priors, written as hazards.

The hazard of a segment-length prior is ``H(k) = p(G_t = 1 | G_{t-1} = k)``: the probability that a
segment that has lasted ``k`` steps ends, so that step ``t`` starts a new one. A distribution
``P_len`` of segment lengths has the hazard ``H(k) = P_len(k) / P_len(len >= k)``.

- :class:`ConstantHazard`: memoryless (geometric) segment lengths, the paper's "prior 1" (``1 / 80``).
- :class:`ClippedNormalHazard`: the exact hazard of ``max(int(N(mean, std^2)), min_length)``, the
  segment lengths of the authors' released code (80, 20, 10).
- :class:`LengthDistributionHazard`: the exact hazard of any distribution given as a pmf; with
  :func:`hazard_from_samples` / :func:`hazard_from_sampler` it is the Monte-Carlo estimate from
  simulated segmentations, the paper's "prior 2".
- :class:`CallableHazard`: any user function ``H(k)``.

:func:`memoryless_hazard` is the constant hazard with another prior's mean length;
:func:`effective_hazard` is the Monte-Carlo hazard of *effective* segments (a segment whose context
equals the last one's, within the env's ``change_spec``, merges into it), the prior of what can be
detected from transitions.

:func:`as_hazard` turns a float, a callable, a spec dict or a :class:`Hazard` into a :class:`Hazard`;
:func:`hazard_from_spec` reads the plain description an environment gives of its segment lengths.
"""

from abc import ABC, abstractmethod
from typing import Callable, Mapping, Optional, Tuple, Union

import numpy as np
import torch

from sb3_secbad.validation import check_finite_array, check_positive_int, check_probability

HazardLike = Union[float, "Hazard", Callable[[np.ndarray], np.ndarray], Mapping]

#: names accepted by :func:`hazard_from_spec`, with their parameters
SEGMENT_DISTRIBUTIONS = {
    "clipped_normal": ("mean", "std", "min_length"),
    "geometric": ("rate",),
    "fixed": ("length",),
}


class Hazard(ABC):
    """A segment-length prior as its hazard ``H(k) = p(G_t = 1 | G_{t-1} = k)``, ``k >= 1``."""

    #: whether H(k) = 0 is allowed (a distribution with a minimum length has it below that length)
    allows_zero: bool = False

    def __call__(self, k: Union[int, np.ndarray]) -> np.ndarray:
        """
        :param k: previous segment length(s), integers >= 1
        :return: H(k) as float64, same shape as ``k``
        """
        lengths = np.asarray(k)
        if not np.issubdtype(lengths.dtype, np.integer) or (lengths < 1).any():
            raise ValueError(f"k: expected integer segment lengths >= 1, got {k!r}")
        return self._values(lengths.astype(np.int64))

    @abstractmethod
    def _values(self, k: np.ndarray) -> np.ndarray:
        """H(k) for an int64 array ``k >= 1``."""

    def log_tables(self, n: int) -> Tuple[np.ndarray, np.ndarray]:
        """``log H(k)`` and ``log(1 - H(k))`` for ``k = 1..n``, checked to lie in the allowed range.

        :param n: number of lengths
        :return: two float64 arrays of shape ``(n,)``
        """
        values = np.asarray(self._values(np.arange(1, n + 1, dtype=np.int64)), dtype=np.float64)
        if values.shape != (n,):
            raise ValueError(f"hazard: expected H(k) of shape ({n},) for k of shape ({n},), got {values.shape}")
        low_ok = values >= 0.0 if self.allows_zero else values > 0.0
        bad = ~(np.isfinite(values) & low_ok & (values <= 1.0))
        if bad.any():
            k = int(np.argmax(bad)) + 1
            interval = "[0, 1]" if self.allows_zero else "(0, 1]"
            raise ValueError(f"hazard: expected H(k) in {interval}, got H({k}) = {values[k - 1]}")
        with np.errstate(divide="ignore"):
            return np.log(values), np.log1p(-values)

    def mean_length(self, max_length: int = 1_000_000) -> float:
        """Mean segment length, ``sum_k P(len >= k)`` from the hazard, summed until the survival
        is below 1e-12 (at most ``max_length`` lengths; subclasses with a closed form override it).

        :param max_length: the longest length summed
        """
        survival, total, k, block = 1.0, 0.0, 1, 1024
        while k <= max_length and survival > 1e-12:
            hazards = self._values(np.arange(k, min(k + block, max_length + 1), dtype=np.int64))
            # P(len >= j) for the block's j: the survival before each step, then through it
            through = survival * np.cumprod(1.0 - hazards)
            total += survival + float(np.sum(through[:-1]))
            survival = float(through[-1])
            k += hazards.shape[0]
        return total


class ConstantHazard(Hazard):
    """Memoryless segment lengths: ``H(k) = rate`` for every ``k`` (geometric lengths, mean ``1 / rate``).

    :param rate: the hazard, in (0, 1]; the paper's "prior 1" is 1 / 80
    """

    def __init__(self, rate: float = 1.0 / 80.0):
        self.rate = check_probability("rate", rate)

    def _values(self, k: np.ndarray) -> np.ndarray:
        return np.full(k.shape, self.rate)

    def mean_length(self, max_length: int = 1_000_000) -> float:
        """Mean segment length, ``1 / rate``."""
        return 1.0 / self.rate

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ConstantHazard) and other.rate == self.rate

    def __hash__(self) -> int:
        return hash((ConstantHazard, self.rate))

    def __repr__(self) -> str:
        return f"ConstantHazard(rate={self.rate!r})"


class ClippedNormalHazard(Hazard):
    """Exact hazard of segment lengths ``max(int(Y), min_length)`` with ``Y ~ N(mean, std^2)``.

    ``P(len = m) = P(Y < m + 1)`` at ``m = min_length`` and ``P(len = k) = P(k <= Y < k + 1)`` for
    ``k > m``, so ``H(k) = 0`` for ``k < m``, ``H(m) = Phi((m + 1 - mean) / std)`` and
    ``H(k) = 1 - Q((k + 1 - mean) / std) / Q((k - mean) / std)`` for ``k > m``, ``Q`` the normal
    upper tail, evaluated in log space so that it stays exact far in the tail.

    :param mean: mean of the normal
    :param std: standard deviation of the normal, > 0
    :param min_length: the shortest segment, >= 1
    """

    allows_zero = True

    def __init__(self, mean: float = 80.0, std: float = 20.0, min_length: int = 10):
        self.mean = float(check_finite_array("mean", mean, ndim=(0,)))
        self.std = float(check_finite_array("std", std, ndim=(0,)))
        if self.std <= 0:
            raise ValueError(f"std: expected a value > 0, got {std}")
        self.min_length = check_positive_int("min_length", min_length)

    def _values(self, k: np.ndarray) -> np.ndarray:
        kt = torch.as_tensor(k, dtype=torch.float64)
        a = (kt - self.mean) / self.std
        b = (kt + 1.0 - self.mean) / self.std
        # log Q(z) = log Phi(-z)
        tail = -torch.expm1(torch.special.log_ndtr(-b) - torch.special.log_ndtr(-a))
        first = torch.special.ndtr(torch.tensor((self.min_length + 1.0 - self.mean) / self.std, dtype=torch.float64))
        values = torch.where(kt > self.min_length, tail, torch.where(kt == self.min_length, first, 0.0))
        return values.numpy()

    def mean_length(self, max_length: int = 1_000_000) -> float:
        """Mean segment length, summed from the exact pmf."""
        k = np.arange(1, int(self.mean + 40 * self.std) + self.min_length + 2)
        h = self._values(k)
        survival = np.concatenate([[1.0], np.cumprod(1.0 - h)[:-1]])
        return float(np.sum(k * h * survival))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ClippedNormalHazard) and (other.mean, other.std, other.min_length) == (
            self.mean,
            self.std,
            self.min_length,
        )

    def __hash__(self) -> int:
        return hash((ClippedNormalHazard, self.mean, self.std, self.min_length))

    def __repr__(self) -> str:
        return f"ClippedNormalHazard(mean={self.mean!r}, std={self.std!r}, min_length={self.min_length!r})"


class LengthDistributionHazard(Hazard):
    """Exact hazard of a segment-length distribution given by its pmf over lengths ``1..L``.

    ``H(k) = pmf(k) / sum_{j >= k} pmf(j)``; past the last length with mass the segment must end
    (``H = 1``).

    :param pmf: ``pmf[k - 1] = P(len = k)``, non-negative, normalised here
    """

    allows_zero = True

    def __init__(self, pmf: np.ndarray):
        weights = check_finite_array("pmf", pmf, ndim=(1,))
        if (weights < 0).any() or weights.sum() <= 0:
            raise ValueError(f"pmf: expected non-negative weights with a positive sum, got {weights!r}")
        self.pmf = weights / weights.sum()
        survival = np.cumsum(self.pmf[::-1])[::-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            table = np.where(survival > 0, self.pmf / survival, 1.0)
        last = int(np.flatnonzero(self.pmf)[-1])
        table[last:] = 1.0
        self._table = np.clip(table, 0.0, 1.0)

    def _values(self, k: np.ndarray) -> np.ndarray:
        return np.where(k <= self._table.shape[0], self._table[np.minimum(k, self._table.shape[0]) - 1], 1.0)

    def mean_length(self, max_length: int = 1_000_000) -> float:
        """Mean segment length."""
        return float(np.sum(np.arange(1, self.pmf.shape[0] + 1) * self.pmf))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LengthDistributionHazard) and np.array_equal(other.pmf, self.pmf)

    __hash__ = None  # a pmf array is mutable

    def __repr__(self) -> str:
        return f"LengthDistributionHazard(<pmf over 1..{self.pmf.shape[0]}>)"


class CallableHazard(Hazard):
    """A user function ``H(k)``, vectorised over numpy int arrays of previous lengths ``k >= 1``.

    Its values are checked to lie in (0, 1] whenever a table of them is built.

    :param function: ``H(k)``
    """

    def __init__(self, function: Callable[[np.ndarray], np.ndarray]):
        if not callable(function):
            raise ValueError(f"hazard: expected a callable H(k), got {function!r}")
        self.function = function

    def _values(self, k: np.ndarray) -> np.ndarray:
        values = np.asarray(self.function(k), dtype=np.float64)
        return np.full(k.shape, float(values)) if values.ndim == 0 else values

    def __repr__(self) -> str:
        return f"CallableHazard({self.function!r})"


def hazard_from_samples(lengths: np.ndarray) -> LengthDistributionHazard:
    """Monte-Carlo hazard from sampled segment lengths (the paper's "prior 2").

    :param lengths: observed segment lengths, integers >= 1
    :return: the hazard of their empirical distribution
    """
    samples = np.asarray(lengths)
    if samples.ndim != 1 or samples.size == 0 or not np.issubdtype(samples.dtype, np.integer) or (samples < 1).any():
        raise ValueError(f"lengths: expected a non-empty 1-d array of integers >= 1, got {lengths!r}")
    return LengthDistributionHazard(np.bincount(samples)[1:].astype(np.float64))


def hazard_from_sampler(
    sampler: Callable[[np.random.Generator, int], np.ndarray], n_samples: int = 100_000, seed: int = 0
) -> LengthDistributionHazard:
    """Monte-Carlo hazard of a segment-length sampler without closed form.

    :param sampler: ``sampler(rng, size)`` returns ``size`` segment lengths drawn with ``rng``
    :param n_samples: number of lengths to draw
    :param seed: seed of the generator passed to ``sampler``
    :return: the hazard of the empirical distribution of the draws
    """
    n_samples = check_positive_int("n_samples", n_samples)
    rng = np.random.default_rng(seed)
    return hazard_from_samples(np.asarray(sampler(rng, n_samples)).astype(np.int64).ravel())


def memoryless_hazard(hazard: HazardLike) -> ConstantHazard:
    """The constant hazard with the mean segment length of ``hazard``: ``1 / E[len]``.

    :param hazard: the prior whose mean is kept (anything :func:`as_hazard` reads)
    """
    return ConstantHazard(1.0 / as_hazard(hazard).mean_length())


def effective_hazard(
    sample_duration: Callable[[np.random.Generator], int],
    sample_context: Callable[[np.random.Generator], np.ndarray],
    threshold: float = 0.0,
    period: Optional[float] = None,
    n_segments: int = 100_000,
    seed: int = 0,
) -> LengthDistributionHazard:
    """Monte-Carlo hazard of effective segment lengths: ``n_segments`` segments drawn from a
    piecewise-stable process, each merged into the one before when its latent context does not
    differ from it by more than ``threshold`` (:func:`~sb3_secbad.inference.metrics.effective_changes`).

    Where a segment can redraw the context it had (CheetahDir's two directions: half the changes),
    what the agent's transitions can reveal are the effective segments, which last longer and
    vary more than the drawn ones; their hazard is the prior of what can be detected.

    :param sample_duration: ``sample_duration(rng)``, one segment length
    :param sample_context: ``sample_context(rng)``, one segment's latent context
    :param threshold: largest context change that does not count (the env's ``change_spec``)
    :param period: period of a circular context (angles: ``2 pi``), else None
    :param n_segments: number of segments drawn
    :param seed: seed of the generator
    """
    from sb3_secbad.inference.metrics import effective_changes

    n_segments = check_positive_int("n_segments", n_segments)
    rng = np.random.default_rng(seed)
    durations = np.array([sample_duration(rng) for _ in range(n_segments)], dtype=np.int64)
    contexts = np.stack([np.asarray(sample_context(rng), dtype=np.float64).reshape(-1) for _ in range(n_segments)])
    effective = np.concatenate([[True], effective_changes(contexts[:-1], contexts[1:], threshold, period)])
    ends = np.cumsum(durations)
    starts = np.concatenate([[0], ends[:-1]])[effective]
    lengths = np.diff(np.append(starts, ends[-1]))
    return hazard_from_samples(lengths)


def hazard_from_spec(spec: Mapping) -> Hazard:
    """Exact hazard of an environment's segment-length description.

    The description is a plain mapping, e.g. ``{"name": "clipped_normal", "mean": 80, "std": 20,
    "min_length": 10}``, ``{"name": "geometric", "rate": 0.0125}`` or ``{"name": "fixed",
    "length": 50}`` (see :data:`SEGMENT_DISTRIBUTIONS`).

    :param spec: the description
    :return: its hazard
    """
    if not isinstance(spec, Mapping) or spec.get("name") not in SEGMENT_DISTRIBUTIONS:
        raise ValueError(f"spec: expected a mapping with 'name' in {sorted(SEGMENT_DISTRIBUTIONS)}, got {spec!r}")
    name = spec["name"]
    expected = set(SEGMENT_DISTRIBUTIONS[name])
    given = set(spec) - {"name"}
    if given != expected:
        raise ValueError(f"spec: '{name}' takes parameters {sorted(expected)}, got {sorted(given)}")
    if name == "clipped_normal":
        return ClippedNormalHazard(spec["mean"], spec["std"], spec["min_length"])
    if name == "geometric":
        return ConstantHazard(spec["rate"])
    length = check_positive_int("length", spec["length"])
    return LengthDistributionHazard(np.eye(length)[-1])


def as_hazard(hazard: HazardLike) -> Hazard:
    """Turn a float (constant hazard, in (0, 1]), a callable ``H(k)``, a spec mapping
    (:func:`hazard_from_spec`) or a :class:`Hazard` into a :class:`Hazard`.

    :param hazard: the prior
    :return: the :class:`Hazard`
    """
    if isinstance(hazard, Hazard):
        return hazard
    if isinstance(hazard, Mapping):
        return hazard_from_spec(hazard)
    if callable(hazard):
        return CallableHazard(hazard)
    return ConstantHazard(check_probability("hazard", hazard))
