"""Segment-length priors and the online posterior over the current segment length G_t.

Pure numpy/torch; no Stable-Baselines3 here.
"""

from sb3_secbad.inference.backward import sample_segmentation
from sb3_secbad.inference.categorical import (
    CategoricalSegmentModel,
    categorical_length_posterior,
    categorical_segment_posterior,
    episode_belief,
)
from sb3_secbad.inference.gaussian import GaussianSegmentModel, gaussian_filter_series, gaussian_segment_posterior
from sb3_secbad.inference.hazards import (
    SEGMENT_DISTRIBUTIONS,
    CallableHazard,
    ClippedNormalHazard,
    ConstantHazard,
    Hazard,
    LengthDistributionHazard,
    as_hazard,
    effective_hazard,
    hazard_from_sampler,
    hazard_from_samples,
    hazard_from_spec,
    memoryless_hazard,
)
from sb3_secbad.inference.metrics import (
    DETECTION_KEYS,
    MAP_ERROR_CLASSES,
    MAP_OFFSET_CLASSES,
    detection_summary,
    effective_changes,
    effective_segmentation,
    episode_detection_counts,
    held_map_length,
    map_error_counts,
    map_error_offsets,
    map_error_summary,
    misplacement_margins,
    pooled_misplacement_margins,
    segment_detection_metrics,
)
from sb3_secbad.inference.segment_filter import SegmentLengthFilter
from sb3_secbad.inference.traces import TRUTH_KEYS, EpisodeTrace, TraceBuilder, truth_of

__all__ = [
    "DETECTION_KEYS",
    "MAP_ERROR_CLASSES",
    "MAP_OFFSET_CLASSES",
    "SEGMENT_DISTRIBUTIONS",
    "TRUTH_KEYS",
    "CallableHazard",
    "CategoricalSegmentModel",
    "ClippedNormalHazard",
    "ConstantHazard",
    "EpisodeTrace",
    "GaussianSegmentModel",
    "Hazard",
    "LengthDistributionHazard",
    "SegmentLengthFilter",
    "TraceBuilder",
    "as_hazard",
    "categorical_length_posterior",
    "categorical_segment_posterior",
    "detection_summary",
    "episode_detection_counts",
    "effective_changes",
    "effective_hazard",
    "effective_segmentation",
    "episode_belief",
    "gaussian_filter_series",
    "gaussian_segment_posterior",
    "hazard_from_sampler",
    "hazard_from_samples",
    "hazard_from_spec",
    "held_map_length",
    "map_error_counts",
    "map_error_offsets",
    "map_error_summary",
    "misplacement_margins",
    "pooled_misplacement_margins",
    "memoryless_hazard",
    "sample_segmentation",
    "segment_detection_metrics",
    "truth_of",
]
