"""Network traces for SeCBAD-RTC-v0: read and write AlphaRTC's JSON and MahiMahi's format.

Both become a :class:`LinkTrace`, a piecewise-constant sequence of link conditions (capacity, RTT,
random loss) that the environment replays in a loop.

- **AlphaRTC JSON**: ``{"type": "video", "downlink": {}, "uplink": {"trace_pattern": [...]}}`` with
  one segment per entry: ``duration`` (ms, > 0), ``capacity`` (kbps, > 0), ``loss`` (percent,
  0..100, default 0), ``rtt`` (ms, >= 0, default the loader's ``rtt_ms``); ``jitter`` is accepted and
  ignored (the link model has no jitter).
- **MahiMahi**: one line per 1500-byte delivery opportunity, an integer timestamp in ms,
  non-decreasing; the trace repeats after its last timestamp. It is turned into a capacity per
  ``bin_ms`` bin (opportunities x 1500 bytes / bin; a bin without any opportunity gets
  :data:`MIN_CAPACITY_BPS`, the link model needs a positive rate), with a constant RTT and no loss.
"""

import json
import os
from dataclasses import dataclass
from typing import List, Sequence, Tuple, Union

import numpy as np

#: bytes per MahiMahi delivery opportunity
MAHIMAHI_PACKET_BYTES = 1500
#: capacity given to a MahiMahi bin without delivery opportunities (bit/s)
MIN_CAPACITY_BPS = 1000.0

PathLike = Union[str, os.PathLike]


@dataclass(frozen=True)
class LinkTrace:
    """Piecewise-constant link conditions, replayed in a loop.

    :param durations: length of each segment (s), > 0
    :param capacity_bps: bottleneck capacity of each segment (bit/s), > 0
    :param rtt: round-trip propagation time of each segment (s), >= 0
    :param loss: random loss probability of each segment, in [0, 1]
    :param name: where the trace came from
    """

    durations: np.ndarray
    capacity_bps: np.ndarray
    rtt: np.ndarray
    loss: np.ndarray
    name: str = "trace"

    def __post_init__(self):
        arrays = {
            key: np.asarray(getattr(self, key), dtype=np.float64).reshape(-1)
            for key in ("durations", "capacity_bps", "rtt", "loss")
        }
        if len({array.shape for array in arrays.values()}) != 1 or arrays["durations"].size == 0:
            shapes = {key: array.shape for key, array in arrays.items()}
            raise ValueError(f"trace {self.name}: expected one or more segments with equal-length fields, got shapes {shapes}")
        for key, ok, expected in (
            ("durations", lambda v: v > 0, "> 0"),
            ("capacity_bps", lambda v: v > 0, "> 0"),
            ("rtt", lambda v: v >= 0, ">= 0"),
            ("loss", lambda v: (v >= 0) & (v <= 1), "in [0, 1]"),
        ):
            bad = np.flatnonzero(~(np.isfinite(arrays[key]) & ok(arrays[key])))
            if bad.size:
                raise ValueError(
                    f"trace {self.name}: segment {bad[0]} {key} must be finite and {expected}, got {arrays[key][bad[0]]!r}"
                )
            object.__setattr__(self, key, arrays[key])
        object.__setattr__(self, "_ends", np.cumsum(arrays["durations"]))

    @property
    def total_duration(self) -> float:
        """Length of one pass through the trace (s)."""
        return float(self._ends[-1])

    def segment_at(self, t: float) -> int:
        """Index of the segment in force at time ``t`` (s), the trace looping."""
        return int(np.searchsorted(self._ends, t % self.total_duration, side="right"))

    def intervals(self, t0: float, t1: float) -> List[Tuple[float, float, int]]:
        """Split ``[t0, t1)`` at segment boundaries: ``(start, end, segment index)`` pieces."""
        pieces = []
        start = t0
        while start < t1:
            period_start = np.floor(start / self.total_duration) * self.total_duration
            index = int(np.searchsorted(self._ends, start - period_start, side="right"))
            if index >= len(self._ends):  # rounding at the end of a period
                period_start += self.total_duration
                index = 0
            end = min(t1, period_start + self._ends[index])
            if end <= start:  # guard against a zero-length piece from rounding
                end = min(t1, np.nextafter(start, np.inf))
            pieces.append((start, end, index))
            start = end
        return pieces


def _fail(path: PathLike, message: str) -> None:
    raise ValueError(f"trace {os.fspath(path)}: {message}")


def _read_text(path: PathLike) -> str:
    try:
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
    except OSError as error:
        raise ValueError(f"trace {os.fspath(path)}: cannot read the file ({error.strerror})") from error
    if not text.strip():
        _fail(path, "the file is empty")
    return text


def load_alphartc_trace(path: PathLike, rtt_ms: float = 100.0) -> LinkTrace:
    """Read an AlphaRTC JSON trace (module docstring).

    :param path: the JSON file
    :param rtt_ms: RTT of segments that give none (ms)
    :return: the trace
    """
    text = _read_text(path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(
            f"trace {os.fspath(path)}: not valid JSON (line {error.lineno}, column {error.colno}: {error.msg})"
        ) from error
    pattern = document.get("uplink", {}).get("trace_pattern") if isinstance(document, dict) else None
    if not isinstance(pattern, list) or not pattern:
        _fail(path, 'expected {"uplink": {"trace_pattern": [segments...]}} with at least one segment')
    columns = {key: [] for key in ("duration", "capacity", "loss", "rtt")}
    for index, segment in enumerate(pattern):
        if not isinstance(segment, dict) or "duration" not in segment or "capacity" not in segment:
            _fail(path, f"segment {index}: expected an object with 'duration' (ms) and 'capacity' (kbps), got {segment!r}")
        for key, default in (("duration", None), ("capacity", None), ("loss", 0.0), ("rtt", rtt_ms)):
            value = segment.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                _fail(path, f"segment {index}: '{key}' must be a number, got {value!r}")
            columns[key].append(float(value))
        if columns["capacity"][-1] <= 0:
            _fail(path, f"segment {index}: 'capacity' must be > 0 kbps, got {segment['capacity']!r}")
        if columns["duration"][-1] <= 0:
            _fail(path, f"segment {index}: 'duration' must be > 0 ms, got {segment['duration']!r}")
        if not 0 <= columns["loss"][-1] <= 100:
            _fail(path, f"segment {index}: 'loss' must be a percentage in [0, 100], got {segment.get('loss')!r}")
        if columns["rtt"][-1] < 0:
            _fail(path, f"segment {index}: 'rtt' must be >= 0 ms, got {segment.get('rtt')!r}")
    return LinkTrace(
        durations=np.array(columns["duration"]) / 1000.0,
        capacity_bps=np.array(columns["capacity"]) * 1000.0,
        rtt=np.array(columns["rtt"]) / 1000.0,
        loss=np.array(columns["loss"]) / 100.0,
        name=os.fspath(path),
    )


def save_alphartc_trace(trace: LinkTrace, path: PathLike) -> None:
    """Write ``trace`` as AlphaRTC JSON (durations and RTT in ms, capacity in kbps, loss in percent)."""
    pattern = [
        {
            "duration": _plain_number(duration * 1000.0),
            "capacity": _plain_number(capacity / 1000.0),
            "loss": _plain_number(loss * 100.0),
            "rtt": _plain_number(rtt * 1000.0),
            "jitter": 0,
        }
        for duration, capacity, loss, rtt in zip(trace.durations, trace.capacity_bps, trace.loss, trace.rtt)
    ]
    document = {"type": "video", "downlink": {}, "uplink": {"trace_pattern": pattern}}
    _write_text(path, json.dumps(document, indent=2) + "\n")


def _plain_number(value: float) -> Union[int, float]:
    """An integer where the value is one (to the 1e-9), else a float rounded to 9 digits."""
    rounded = round(float(value), 9)
    return int(round(rounded)) if abs(rounded - round(rounded)) < 1e-9 else rounded


def load_mahimahi_trace(path: PathLike, bin_ms: float = 1000.0, rtt_ms: float = 100.0) -> LinkTrace:
    """Read a MahiMahi trace (module docstring) as one capacity per ``bin_ms`` bin.

    :param path: the trace file, one integer timestamp (ms) per line
    :param bin_ms: width of the capacity bins (ms)
    :param rtt_ms: the link's RTT (ms); MahiMahi traces hold none
    :return: the trace (no random loss)
    """
    if not np.isfinite(bin_ms) or bin_ms <= 0:
        raise ValueError(f"mahimahi_bin_ms: expected a float > 0, got {bin_ms!r}")
    timestamps = mahimahi_timestamps(path)
    period = float(timestamps[-1])
    if period <= 0:
        _fail(path, f"the last timestamp must be > 0 ms (the trace's period), got {timestamps[-1]}")
    n_bins = int(np.ceil(period / bin_ms))
    edges = np.minimum(np.arange(n_bins + 1) * float(bin_ms), period)
    # opportunity at time s (ms) falls in bin ceil(s / bin) - 1: (k * bin, (k + 1) * bin]; time 0 in bin 0
    counts = np.bincount(np.clip(np.ceil(timestamps / bin_ms).astype(np.int64) - 1, 0, n_bins - 1), minlength=n_bins)
    durations = np.diff(edges) / 1000.0
    capacity = np.maximum(counts * MAHIMAHI_PACKET_BYTES * 8 / durations, MIN_CAPACITY_BPS)
    return LinkTrace(durations, capacity, np.full(n_bins, rtt_ms / 1000.0), np.zeros(n_bins), name=os.fspath(path))


def mahimahi_timestamps(path: PathLike) -> np.ndarray:
    """The delivery-opportunity timestamps (ms, int64) of a MahiMahi trace, checked."""
    text = _read_text(path)
    values = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        token = line.strip()
        if not token:
            continue
        if not token.isdigit():
            _fail(path, f"line {line_number}: expected a non-negative integer timestamp in ms, got {token!r}")
        values.append(int(token))
    timestamps = np.array(values, dtype=np.int64)
    decreasing = np.flatnonzero(np.diff(timestamps) < 0)
    if decreasing.size:
        _fail(path, f"timestamps must not decrease, got {timestamps[decreasing[0]]} then {timestamps[decreasing[0] + 1]}")
    return timestamps


def mahimahi_from_capacity(durations_ms: Sequence[float], capacity_bps: Sequence[float]) -> np.ndarray:
    """Delivery-opportunity timestamps (ms) of a link with piecewise-constant capacity.

    The k-th opportunity comes when the link has carried k x 1500 bytes (rounded up to a whole ms);
    a last one marks the end of the trace, so the trace's period is the sum of the durations.

    :param durations_ms: length of each segment (ms)
    :param capacity_bps: capacity of each segment (bit/s)
    """
    stamps, start, carried = [], 0.0, 0.0
    for duration, capacity in zip(durations_ms, capacity_bps):
        per_ms = capacity / (MAHIMAHI_PACKET_BYTES * 8) / 1000.0
        if per_ms > 0:
            total = carried + per_ms * duration
            k = np.arange(np.floor(carried) + 1, np.floor(total + 1e-9) + 1)
            stamps.append(np.ceil(start + (k - carried) / per_ms - 1e-9))
            carried = total
        start += duration
    timestamps = np.concatenate(stamps + [np.zeros(0)]).astype(np.int64)
    if timestamps.size == 0 or timestamps[-1] < round(start):
        timestamps = np.append(timestamps, int(round(start)))
    return timestamps


def save_mahimahi_trace(timestamps_ms: Sequence[int], path: PathLike) -> None:
    """Write delivery-opportunity timestamps (ms) as a MahiMahi trace, one per line."""
    stamps = np.asarray(timestamps_ms, dtype=np.int64)
    if stamps.size == 0 or np.any(np.diff(stamps) < 0) or stamps[0] < 0:
        raise ValueError("timestamps_ms: expected a non-empty, non-decreasing sequence of integers >= 0")
    _write_text(path, "".join(f"{value}\n" for value in stamps))


def _write_text(path: PathLike, text: str) -> None:
    """Write atomically: a temporary file beside ``path``, then a rename."""
    temporary = f"{os.fspath(path)}.tmp{os.getpid()}"
    with open(temporary, "w", encoding="utf-8") as handle:
        handle.write(text)
    os.replace(temporary, path)


def load_trace(path: PathLike, mahimahi_bin_ms: float = 1000.0, rtt_ms: float = 100.0) -> LinkTrace:
    """Read a trace of either format: JSON (the file starts with ``{``) is AlphaRTC's, anything else
    MahiMahi's.

    :param path: the trace file
    :param mahimahi_bin_ms: capacity bin width for MahiMahi traces (ms)
    :param rtt_ms: RTT where the trace gives none (ms)
    """
    if _read_text(path).lstrip().startswith("{"):
        return load_alphartc_trace(path, rtt_ms=rtt_ms)
    return load_mahimahi_trace(path, bin_ms=mahimahi_bin_ms, rtt_ms=rtt_ms)
