"""Segment-detection metrics of an online segment-length estimate against the true segmentation.

A *detection* happens at step ``t >= 2`` when the most probable length G*_t does not continue the
previous one (``G*_t != G*_{t-1} + 1``): the estimator now places the current segment's start
elsewhere. A true change point ``c`` (a step with ``segment_start``, the episode's first excluded) is
detected when an unmatched detection falls in ``[c, c + tolerance]``; the earliest one is matched and
its delay is ``t - c``. Unmatched detections are false alarms.
"""

from typing import Dict

import numpy as np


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
        G*_t = G_t), and the counts ``n_changes``, ``n_detections``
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
        detections = list(np.flatnonzero(episode_estimate[1:] != episode_estimate[:-1] + 1) + 1)
        changes = np.flatnonzero(episode_starts[1:]) + 1
        n_changes += len(changes)
        n_detections += len(detections)
        for change in changes:
            hits = [t for t in detections if change <= t <= change + tolerance]
            if hits:
                detections.remove(hits[0])
                delays.append(hits[0] - change)
                matched += 1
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
    }
