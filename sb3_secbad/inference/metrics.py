"""Segment-detection metrics of an online segment-length estimate against the true segmentation.

A *detection* happens at step ``t >= 2`` when the most probable length G*_t does not continue the
previous one (``G*_t != G*_{t-1} + 1``): the estimator now places the current segment's start
elsewhere. A true change point ``c`` (a step with ``segment_start``, the episode's first excluded) is
detected when an unmatched detection falls in ``[c, c + tolerance]``; the earliest one is matched and
its delay is ``t - c``. Unmatched detections are false alarms.

*Effective* changes (:func:`effective_segmentation`): a change point whose new latent context equals
the old one, or differs from it by no more than a task-defined threshold (CheetahDir redraws the
same direction half of the time), leaves no trace in the data. The effective segmentation merges
the segments on either side of such a change; its metrics count only the changes that can be
detected, and a detection at a merged change is a false alarm. Each environment states its
threshold in ``change_spec`` (``{"threshold": float, "period": float or None}``).
"""

from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from sb3_secbad.inference.traces import EpisodeTrace

#: the detection metrics of :func:`detection_summary` (each also with the suffix ``_effective``)
DETECTION_KEYS = ("f1", "precision", "recall", "mean_delay", "false_alarms_per_100", "map_accuracy")


def match_changes(changes: Sequence[int], detections: Sequence[int], tolerance: int = 5) -> List[Optional[int]]:
    """Match each change point to the first unmatched detection within ``tolerance`` steps after it
    (changes in order): the delay of each change's detection, ``None`` where it was missed.

    :param changes: steps of the change points, increasing
    :param detections: steps where G*_t did not grow by one (the estimator's change points)
    :param tolerance: largest delay that still counts
    """
    unmatched = list(detections)
    delays: List[Optional[int]] = []
    for change in changes:
        hits = [t for t in unmatched if change <= t <= change + tolerance]
        if hits:
            unmatched.remove(hits[0])
        delays.append(hits[0] - change if hits else None)
    return delays


def detections_of(map_length: np.ndarray) -> np.ndarray:
    """The steps of one episode where G*_t is not G*_{t-1} + 1: the estimator's change points."""
    estimate = np.asarray(map_length)
    return np.flatnonzero(estimate[1:] != estimate[:-1] + 1) + 1


def held_map_length(posterior: np.ndarray, margin: float, placement_margin: float = 0.0) -> np.ndarray:
    """A G*_t that holds the current segment's start until another start clearly wins: at each step
    the held estimate ``G*_{t-1} + 1`` is kept unless the most probable length is more probable than
    it by more than ``margin`` nats (or the held length has no mass); then the most probable length
    is taken, or with ``placement_margin`` the longest length within that many nats of it. It reads
    the same posterior as the plain MAP (``margin = 0``: the MAP up to ties) and stops the MAP's
    flicker between competing starts of nearly equal mass from counting as changes.

    The placement (not the paper's): once a change is found, the starts at its step and a few steps
    after it can be nearly tied, and the most probable of them need not be the earliest; a start
    placed late stays wrong for the whole segment, so the switch takes the earliest of the near-ties.

    :param posterior: ``(T, L)`` with ``[t - 1, g - 1] = p(G_t = g | data_1:t)``, one episode
    :param margin: log-probability margin (nats) a new start needs over the held one, >= 0
    :param placement_margin: at a switch, the longest length within this many nats of the most
        probable is taken, >= 0; 0: the most probable
    :return: ``(T,)`` int64 G*_t
    """
    probabilities = np.asarray(posterior, dtype=np.float64)
    if probabilities.ndim != 2 or probabilities.shape[0] == 0:
        raise ValueError(f"posterior: expected a (T, L) array with T >= 1, got shape {probabilities.shape}")
    for name, value in (("margin", margin), ("placement_margin", placement_margin)):
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name}: expected a finite value >= 0 (nats), got {value!r}")
    with np.errstate(divide="ignore"):
        log_posterior = np.log(probabilities)
    top, best = log_posterior.max(axis=1), log_posterior.argmax(axis=1)
    if placement_margin > 0:
        # the last (longest) index within placement_margin of the best, per step
        within = log_posterior >= top[:, None] - placement_margin
        best = probabilities.shape[1] - 1 - within[:, ::-1].argmax(axis=1)
    estimate = np.empty(probabilities.shape[0], dtype=np.int64)
    estimate[0] = best[0] + 1
    for t in range(1, probabilities.shape[0]):
        held = estimate[t - 1] + 1
        keep = held <= probabilities.shape[1] and top[t] - log_posterior[t, held - 1] <= margin
        estimate[t] = held if keep else best[t] + 1
    return estimate


def segment_detection_metrics(
    segment_start: np.ndarray, map_length: np.ndarray, true_length: np.ndarray, tolerance: int = 5
) -> Dict[str, float]:
    """Detection quality of G*_t over one or more episodes.

    :param segment_start: ``(T,)`` or ``(n, T)`` bool, the true segment starts (row 0 = episode start)
    :param map_length: same shape, the estimator's G*_t
    :param true_length: same shape, the true G_t
    :param tolerance: largest delay (steps) that still counts as a detection
    :return: ``precision``, ``recall``, ``f1``, ``mean_delay`` (steps, NaN if nothing detected),
        ``false_alarms_per_100`` (per 100 steps), ``map_accuracy`` (fraction of steps with
        G*_t = G_t), and the counts ``n_changes``, ``n_detections``, ``n_matched`` and ``n_steps``
    """
    starts = np.atleast_2d(np.asarray(segment_start, dtype=bool))
    estimate = np.atleast_2d(np.asarray(map_length))
    truth = np.atleast_2d(np.asarray(true_length))
    if not (starts.shape == estimate.shape == truth.shape):
        raise ValueError(
            f"segment_start, map_length, true_length: expected one shape, got {starts.shape}, {estimate.shape}, {truth.shape}"
        )
    n_changes = n_detections = matched = 0
    delays = []
    for episode_starts, episode_estimate in zip(starts, estimate):
        detections = detections_of(episode_estimate)
        changes = np.flatnonzero(episode_starts[1:]) + 1
        n_changes += len(changes)
        n_detections += len(detections)
        found = [delay for delay in match_changes(changes, detections, tolerance) if delay is not None]
        delays += found
        matched += len(found)
    precision = matched / n_detections if n_detections else 1.0
    recall = matched / n_changes if n_changes else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "mean_delay": float(np.mean(delays)) if delays else float("nan"),
        "false_alarms_per_100": 100.0 * (n_detections - matched) / truth.size,
        "map_accuracy": float(np.mean(estimate == truth)),
        "n_changes": float(n_changes),
        "n_detections": float(n_detections),
        "n_matched": float(matched),
        "n_steps": float(truth.size),
    }


#: the classes of :func:`map_error_counts`: each step's G*_t is right, or places the segment's start
#: too early within the tolerance after a change (``late``), too early beyond it (``stale``: a change
#: not seen), or too recently (``early``: a start after the true one)
MAP_ERROR_CLASSES = ("right", "late", "stale", "early")


def map_error_counts(map_length: np.ndarray, true_length: np.ndarray, tolerance: int = 5) -> Dict[str, int]:
    """Where G*_t is wrong, step by step: the counts of :data:`MAP_ERROR_CLASSES` over one or more
    episodes (they add up to the number of steps; ``right`` over it is ``map_accuracy``).

    A step with ``G*_t > G_t`` places the current segment's start before the true one: it has not
    seen the last change, ``late`` while ``G_t <= tolerance + 1`` (the detection's delay) and
    ``stale`` after (the change was missed; the error lasts until the next change or a later
    detection). A step with ``G*_t < G_t`` (``early``) places it after the true start: a false alarm
    started a segment, or a detected change was placed after its true step.

    :param map_length: ``(T,)`` or ``(n, T)``, the estimator's G*_t
    :param true_length: same shape, the true G_t (of the effective segmentation, to score effective changes)
    :param tolerance: largest delay (steps) that counts as a detection's, as :func:`segment_detection_metrics`'s
    """
    estimate, truth = np.asarray(map_length), np.asarray(true_length)
    if estimate.shape != truth.shape:
        raise ValueError(f"map_length, true_length: expected one shape, got {estimate.shape} and {truth.shape}")
    too_old = estimate > truth
    return {
        "right": int((estimate == truth).sum()),
        "late": int((too_old & (truth <= tolerance + 1)).sum()),
        "stale": int((too_old & (truth > tolerance + 1)).sum()),
        "early": int((estimate < truth).sum()),
    }


#: the split of ``stale`` and ``early`` steps by how far G*_t's start is from the true one
#: (:func:`map_error_offsets`)
MAP_OFFSET_CLASSES = ("stale_near", "stale_far", "early_near", "early_far")


def map_error_offsets(map_length: np.ndarray, true_length: np.ndarray, tolerance: int = 5) -> Dict[str, int]:
    """The ``stale`` and ``early`` steps of :func:`map_error_counts`, each split by how far the
    start that G*_t places is from the true one: ``near`` within ``tolerance`` steps, ``far``
    beyond.

    A ``stale_far`` step counts from an older segment's start (the change was missed), a
    ``stale_near`` one from a start put up to ``tolerance`` steps before the true one (a change
    found but placed too early). An ``early_far`` step counts from a start deep inside the true
    segment (a false alarm there), an ``early_near`` one from a start up to ``tolerance`` steps
    after the true one (a change placed after its step, or a false alarm right after it: the two
    are one class here, as they are one detection for :func:`segment_detection_metrics`).

    :param map_length: ``(T,)`` or ``(n, T)``, the estimator's G*_t
    :param true_length: same shape, the true G_t (of the effective segmentation)
    :param tolerance: largest delay (steps) that counts as a detection's, as :func:`map_error_counts`'s
    """
    estimate, truth = np.asarray(map_length), np.asarray(true_length)
    if estimate.shape != truth.shape:
        raise ValueError(f"map_length, true_length: expected one shape, got {estimate.shape} and {truth.shape}")
    offset = estimate - truth  # > 0: the placed start is before the true one
    stale = (offset > 0) & (truth > tolerance + 1)
    early = offset < 0
    return {
        "stale_near": int((stale & (offset <= tolerance)).sum()),
        "stale_far": int((stale & (offset > tolerance)).sum()),
        "early_near": int((early & (-offset <= tolerance)).sum()),
        "early_far": int((early & (-offset > tolerance)).sum()),
    }


def misplacement_margins(
    posterior: np.ndarray, map_length: np.ndarray, true_length: np.ndarray, tolerance: int = 5
) -> np.ndarray:
    """How strongly a posterior prefers a misplaced start: at each step of one episode where G*_t
    places the start 1 to ``tolerance`` steps after the true one (the ``early_near`` steps of
    :func:`map_error_offsets`), ``log p(G_t = G*_t) - log p(G_t = true)`` in nats (``inf`` where the
    true length has no mass or lies beyond the posterior's lengths). A small margin is a near-tie
    that a reading of the same posterior can place right (``held_map_length``'s
    ``placement_margin``); a large one is the likelihood's preference.

    :param posterior: ``(T, L)`` with ``[t - 1, g - 1] = p(G_t = g | data_1:t)``
    :param map_length: ``(T,)`` the G*_t read from it
    :param true_length: ``(T,)`` the true G_t (of the effective segmentation)
    :param tolerance: the largest offset that counts as near
    :return: ``(n,)`` float64, one per such step, in step order
    """
    probabilities = np.asarray(posterior, dtype=np.float64)
    estimate, truth = np.asarray(map_length), np.asarray(true_length)
    if probabilities.ndim != 2 or estimate.shape != (probabilities.shape[0],) or truth.shape != estimate.shape:
        raise ValueError(
            f"posterior, map_length, true_length: expected (T, L), (T,) and (T,), got {probabilities.shape}, "
            f"{estimate.shape} and {truth.shape}"
        )
    steps = np.flatnonzero((estimate < truth) & (truth - estimate <= tolerance))
    with np.errstate(divide="ignore"):
        log_posterior = np.log(probabilities)
    held = log_posterior[steps, estimate[steps] - 1]
    inside = truth[steps] <= probabilities.shape[1]
    true = np.full(len(steps), -np.inf)
    true[inside] = log_posterior[steps[inside], truth[steps[inside]] - 1]
    return held - true


def context_change_size(previous: np.ndarray, current: np.ndarray, period: Optional[float] = None) -> np.ndarray:
    """How far the latent context moved from ``previous`` to ``current`` (``(..., d)`` each):
    ``max_i d(previous_i, current_i)``, ``d`` the absolute difference, taken around the circle when
    ``period`` is given (angles: ``period = 2 pi``, so 0.1 and 6.2 rad are 0.18 apart).

    :return: float array of the leading shape
    """
    difference = np.abs(np.asarray(current, dtype=np.float64) - np.asarray(previous, dtype=np.float64))
    if period is not None:
        difference = np.minimum(difference % period, period - difference % period)
    return difference.max(axis=-1)


def effective_changes(
    previous: np.ndarray, current: np.ndarray, threshold: float = 0.0, period: Optional[float] = None
) -> np.ndarray:
    """Whether a move of the latent context from ``previous`` to ``current`` is effective: its
    :func:`context_change_size` is above ``threshold``.

    :return: bool array of the leading shape
    """
    return context_change_size(previous, current, period) > threshold


def effective_segmentation(
    segment_start: np.ndarray, latent_context: np.ndarray, threshold: float = 0.0, period: Optional[float] = None
) -> Tuple[np.ndarray, np.ndarray]:
    """The segmentation that keeps only effective changes, and its segment lengths.

    A change at step ``c`` is effective when ``max_i d(latent[c, i], latent[c - 1, i]) > threshold``,
    with ``d`` the absolute difference, taken around the circle when ``period`` is given (angles:
    ``period = 2 pi``, so 0.1 and 6.2 rad are 0.18 apart). Row 0 (the episode start) always starts a
    segment.

    :param segment_start: ``(T,)`` or ``(n, T)`` bool, the true segment starts
    :param latent_context: ``(T, d)`` or ``(n, T, d)`` (or without the last axis for d = 1), the
        latent context of each step
    :param threshold: largest change that does not count
    :param period: period of a circular context (``None``: not circular)
    :return: ``(starts, lengths)``, bool and int arrays of ``segment_start``'s shape: the effective
        starts and the effective G_t (steps since the last effective start, 1 on it)
    """
    starts = np.asarray(segment_start, dtype=bool)
    latent = np.asarray(latent_context, dtype=np.float64)
    if latent.ndim == starts.ndim:
        latent = latent[..., None]
    if latent.shape[:-1] != starts.shape:
        raise ValueError(f"latent_context: expected leading shape {starts.shape} (that of segment_start), got {latent.shape}")
    effective = starts.copy()
    effective[..., 1:] &= effective_changes(latent[..., :-1, :], latent[..., 1:, :], threshold, period)
    effective[..., 0] = True
    steps = np.broadcast_to(np.arange(starts.shape[-1]), starts.shape)
    last_start = np.maximum.accumulate(np.where(effective, steps, 0), axis=-1)
    return effective, steps - last_start + 1


def _pooled(results: Sequence[Mapping[str, float]]) -> Dict[str, Optional[float]]:
    """Detection metrics over episodes from their pooled counts (micro averages): an episode without
    changes adds no recall of 1, and one without detections no precision of 1."""
    changes = sum(r["n_changes"] for r in results)
    detections = sum(r["n_detections"] for r in results)
    matched = sum(r["n_matched"] for r in results)
    steps = sum(r["n_steps"] for r in results)
    precision = matched / detections if detections else 1.0
    recall = matched / changes if changes else 1.0
    total_delay = sum(r["mean_delay"] * r["n_matched"] for r in results if r["n_matched"])
    return {
        "precision": precision,
        "recall": recall,
        "f1": 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0,
        "mean_delay": total_delay / matched if matched else None,
        "false_alarms_per_100": 100.0 * (detections - matched) / steps,
        "map_accuracy": sum(r["map_accuracy"] * r["n_steps"] for r in results) / steps,
        "n_changes": changes,
        "n_detections": detections,
    }


def detection_summary(
    episodes: Sequence[EpisodeTrace], tolerance: int = 5, change_spec: Optional[Mapping[str, float]] = None
) -> Dict[str, Optional[float]]:
    """Detection metrics of G*_t over episodes, on all changes and on effective ones.

    The metrics pool the episodes' counts (matched detections, detections, changes, steps), so a
    detector that never fires gets F1 0 even where some episodes have no change to find.

    :param episodes: the :class:`~sb3_secbad.inference.traces.EpisodeTrace` of each episode (its
        ``segment_start``, ``map_length``, ``true_length`` and ``latent_context``; the effective
        changes are those of ``latent_context`` under ``change_spec``)
    :param tolerance: largest delay that still counts as a detection
    :param change_spec: the env's ``{"threshold", "period"}`` (default: any change of the context
        counts)
    :return: the :data:`DETECTION_KEYS` (``mean_delay`` ``None`` when nothing was detected), the
        same with the suffix ``_effective``, and the counts ``n_changes``, ``n_changes_effective``,
        ``n_detections``
    """
    raw = []
    for episode in _checked_traces(episodes):
        raw.append(segment_detection_metrics(episode.segment_start, episode.map_length, episode.true_length, tolerance))
    summary = _pooled(raw)
    pooled_effective = _pooled(episode_detection_counts(episodes, tolerance, change_spec))
    summary.update({f"{key}_effective": pooled_effective[key] for key in DETECTION_KEYS})
    summary["n_changes_effective"] = pooled_effective["n_changes"]
    return summary


def episode_detection_counts(
    episodes: Sequence[EpisodeTrace], tolerance: int = 5, change_spec: Optional[Mapping[str, float]] = None
) -> List[Dict[str, float]]:
    """Per episode, :func:`segment_detection_metrics` of G*_t on the effective changes: the counts
    that :func:`detection_summary` pools, kept apart for tests paired by episode.

    :param episodes: as :func:`detection_summary`'s
    :param tolerance: largest delay that still counts as a detection
    :param change_spec: the env's ``{"threshold", "period"}`` (default: any change counts)
    """
    counts = []
    for episode in _checked_traces(episodes):
        effective_starts, effective_length = _effective_segmentation_of(episode, change_spec)
        counts.append(segment_detection_metrics(effective_starts, episode.map_length, effective_length, tolerance))
    return counts


def map_error_summary(
    episodes: Sequence[EpisodeTrace], tolerance: int = 5, change_spec: Optional[Mapping[str, float]] = None
) -> Dict[str, float]:
    """The fraction of the episodes' steps in each class of :func:`map_error_counts`, on the
    effective segmentation (``right`` is ``map_accuracy_effective``), and in each of
    :func:`map_error_offsets` (the split of ``stale`` and ``early``).

    :param episodes: as :func:`detection_summary`'s
    :param tolerance: largest delay that still counts as a detection's
    :param change_spec: the env's ``{"threshold", "period"}`` (default: any change counts)
    """
    totals = dict.fromkeys(MAP_ERROR_CLASSES + MAP_OFFSET_CLASSES, 0)
    for episode in _checked_traces(episodes):
        _, effective_length = _effective_segmentation_of(episode, change_spec)
        for counts in (
            map_error_counts(episode.map_length, effective_length, tolerance),
            map_error_offsets(episode.map_length, effective_length, tolerance),
        ):
            for key, count in counts.items():
                totals[key] += count
    steps = sum(totals[key] for key in MAP_ERROR_CLASSES)
    return {key: count / steps for key, count in totals.items()}


def pooled_misplacement_margins(
    episodes: Sequence[EpisodeTrace],
    tolerance: int = 5,
    change_spec: Optional[Mapping[str, float]] = None,
    posterior: str = "posterior",
) -> np.ndarray:
    """:func:`misplacement_margins` of every episode on its effective segmentation, in episode order.

    :param episodes: as :func:`detection_summary`'s, each with the extra ``posterior``
    :param tolerance: the largest offset that counts as near
    :param change_spec: the env's ``{"threshold", "period"}`` (default: any change counts)
    :param posterior: the name of the extra holding the ``(T, L)`` posterior G*_t was read from
    """
    margins = [np.empty(0)]
    for episode in _checked_traces(episodes):
        _, effective_length = _effective_segmentation_of(episode, change_spec)
        margins.append(misplacement_margins(episode.extras[posterior], episode.map_length, effective_length, tolerance))
    return np.concatenate(margins)


def _effective_segmentation_of(episode: EpisodeTrace, change_spec: Optional[Mapping[str, float]]):
    """:func:`effective_segmentation` of one episode under the env's ``change_spec``."""
    spec = {"threshold": 0.0, "period": None, **(change_spec or {})}
    return effective_segmentation(episode.segment_start, episode.latent_context, spec["threshold"], spec["period"])


def _checked_traces(episodes: Sequence[EpisodeTrace]) -> Sequence[EpisodeTrace]:
    """The episodes, each checked to carry the truth and a G*_t at every step."""
    for episode in episodes:
        if not isinstance(episode, EpisodeTrace):
            raise ValueError(f"episodes: expected EpisodeTrace objects, got {type(episode).__name__}")
        if not episode.has_truth or episode.map_length.shape != episode.segment_start.shape:
            raise ValueError(
                "episodes: expected traces with the true segment lengths (the SeCBAD info contract) and a G*_t at every "
                f"step, got {episode.length} steps, {int((episode.true_length > 0).sum())} with a true length and "
                f"{episode.map_length.size} estimates"
            )
    return episodes
