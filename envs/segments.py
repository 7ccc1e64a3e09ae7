"""The piecewise-stable context process shared by every SeCBAD environment.

A segment lasts ``G^h`` steps, ``G^h`` drawn from a segment-length distribution; each segment draws a
fresh latent context ``c^h`` from the task's prior; at every step the context the task uses is
``x_t = c^h + N(0, noise_std^2)``, redrawn each step. The observation never contains it: it reaches
the agent only through ``info`` (training-time privileged data).

Indexing: the reset step is step 1 of the first segment (``segment_length = 1``,
``segment_start = True``); ``env.step`` moves to step ``t + 1`` *before* the task computes the reward,
so the transition that arrives at step ``t`` is generated under the context of step ``t``.

Segment-length distributions (``segment_distribution`` with ``segment_params``), described to
``sb3_secbad.inference.hazard_from_spec`` by :attr:`SegmentProcess.segment_spec` (a plain dict, so
that environments do not import the library):

- ``"clipped_normal"``: ``max(int(N(mean, std^2)), min_length)``, default mean 80, std 20,
  min_length 10 (the authors' released code);
- ``"geometric"``: constant hazard ``rate`` (lengths ``Geometric(rate)`` on 1, 2, ...), default 1/80;
- ``"fixed"``: every segment lasts ``length`` steps, default 80.
"""

from typing import Any, Callable, Dict, Mapping, Optional, Tuple

import numpy as np

_NOISE_BLOCK = 256

#: default parameters of each segment-length distribution
SEGMENT_DEFAULTS: Dict[str, Dict[str, float]] = {
    "clipped_normal": {"mean": 80.0, "std": 20.0, "min_length": 10},
    "geometric": {"rate": 1.0 / 80.0},
    "fixed": {"length": 80},
}


def _check_segment_params(name: str, params: Mapping[str, Any]) -> Dict[str, Any]:
    if name not in SEGMENT_DEFAULTS:
        raise ValueError(f"segment_distribution: expected one of {sorted(SEGMENT_DEFAULTS)}, got {name!r}")
    unknown = set(params) - set(SEGMENT_DEFAULTS[name])
    if unknown:
        raise ValueError(f"segment_params: '{name}' takes {sorted(SEGMENT_DEFAULTS[name])}, got unknown {sorted(unknown)}")
    merged = {**SEGMENT_DEFAULTS[name], **params}
    if name == "clipped_normal":
        mean, std, min_length = float(merged["mean"]), float(merged["std"]), merged["min_length"]
        if not np.isfinite(std) or std <= 0:
            raise ValueError(f"segment_params: 'std' must be > 0, got {merged['std']!r}")
        if not isinstance(min_length, (int, np.integer)) or isinstance(min_length, bool) or min_length < 1:
            raise ValueError(f"segment_params: 'min_length' must be an integer >= 1, got {min_length!r}")
        if not np.isfinite(mean) or min_length > mean:
            raise ValueError(f"segment_params: 'min_length' ({min_length}) must not exceed 'mean' ({merged['mean']!r})")
        return {"mean": mean, "std": std, "min_length": int(min_length)}
    if name == "geometric":
        rate = float(merged["rate"])
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"segment_params: 'rate' must lie in (0, 1], got {merged['rate']!r}")
        return {"rate": rate}
    length = merged["length"]
    if not isinstance(length, (int, np.integer)) or isinstance(length, bool) or length < 1:
        raise ValueError(f"segment_params: 'length' must be an integer >= 1, got {length!r}")
    return {"length": int(length)}


def check_range(name: str, value, lowest: Optional[float] = None) -> Tuple[float, float]:
    """Check a ``(low, high)`` pair of finite floats with ``low < high`` (and ``lowest <= low`` when
    ``lowest`` is given); returns it as floats."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: expected a (low, high) pair of floats, got {value!r}") from error
    bound = "" if lowest is None else f"{lowest} <= "
    if not (np.isfinite(low) and np.isfinite(high) and low < high and (lowest is None or lowest <= low)):
        raise ValueError(f"{name}: expected finite {bound}low < high, got {value!r}")
    return low, high


def check_noise_std(noise_std: float) -> float:
    """Check a per-step context noise standard deviation (a float >= 0)."""
    value = float(noise_std)
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"noise_std: expected a float >= 0, got {noise_std!r}")
    return value


class SegmentProcess:
    """Segments of random length, each with a fresh latent context, plus per-step noise.

    :param sample_context: draws one segment's latent context, ``sample_context(rng) -> array``
    :param noise_std: std of the per-step noise added to the latent context, >= 0
    :param segment_distribution: ``"clipped_normal"``, ``"geometric"`` or ``"fixed"``
    :param segment_params: parameters of the distribution (missing ones take :data:`SEGMENT_DEFAULTS`)
    """

    def __init__(
        self,
        sample_context: Callable[[np.random.Generator], np.ndarray],
        noise_std: float = 0.0,
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Mapping[str, Any]] = None,
    ):
        self.sample_context = sample_context
        self.noise_std = check_noise_std(noise_std)
        self.segment_distribution = segment_distribution
        self.segment_params = _check_segment_params(segment_distribution, dict(segment_params or {}))
        self.latent_context = np.zeros(0)
        self._latent_float32 = np.zeros(0, dtype=np.float32)
        self.context = np.zeros(0)
        self._noise, self._noise_used = np.zeros((0,)), 0
        self.segment_length = 0
        self.current_duration = 0
        self.segment_start = False

    @property
    def segment_spec(self) -> Dict[str, Any]:
        """The segment-length distribution as ``sb3_secbad.inference.hazard_from_spec`` reads it."""
        return {"name": self.segment_distribution, **self.segment_params}

    def sample_duration(self, rng: np.random.Generator) -> int:
        """Draw one segment length."""
        params = self.segment_params
        if self.segment_distribution == "clipped_normal":
            return max(int(rng.normal(params["mean"], params["std"])), params["min_length"])
        if self.segment_distribution == "geometric":
            return int(rng.geometric(params["rate"]))
        return params["length"]

    def _new_segment(self, rng: np.random.Generator) -> None:
        self.current_duration = self.sample_duration(rng)
        self.latent_context = np.asarray(self.sample_context(rng), dtype=np.float64).reshape(-1)
        self._latent_float32 = self.latent_context.astype(np.float32)
        self.segment_length = 1
        self.segment_start = True

    def _draw_context(self, rng: np.random.Generator) -> None:
        if self.noise_std > 0:
            # noise is drawn in blocks (one generator call per 256 steps: a measurable share of a
            # HalfCheetah step otherwise); the stream stays a function of the reset seed
            if self._noise_used >= self._noise.shape[0]:
                self._noise = self.noise_std * rng.standard_normal((_NOISE_BLOCK,) + self.latent_context.shape)
                self._noise_used = 0
            self.context = self.latent_context + self._noise[self._noise_used]
            self._noise_used += 1
        else:
            self.context = self.latent_context.copy()

    def reset(self, rng: np.random.Generator) -> None:
        """Start the first segment (step 1)."""
        self._new_segment(rng)
        self._noise, self._noise_used = np.zeros((0,)), 0
        self._draw_context(rng)

    def advance(self, rng: np.random.Generator) -> None:
        """Move to the next step: the segment goes on, or a new one starts with a fresh context."""
        if self.segment_length >= self.current_duration:
            self._new_segment(rng)
        else:
            self.segment_length += 1
            self.segment_start = False
        self._draw_context(rng)

    def write_info(self, info: Dict[str, Any]) -> Dict[str, Any]:
        """Write the info contract into ``info`` (fresh objects): ``context`` (x_t),
        ``latent_context`` (c^h), ``segment_start`` and ``segment_length`` (G_t).

        :param info: the step's info dict
        :return: ``info``
        """
        info["context"] = self.context.astype(np.float32)
        info["latent_context"] = self._latent_float32.copy()
        info["segment_start"] = self.segment_start
        info["segment_length"] = self.segment_length
        return info
