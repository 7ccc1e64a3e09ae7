"""The SeCBAD belief model: VAE, online joint inference, segment-restricted ELBO (torch, no SB3)."""

from sb3_secbad.belief.elbo import (
    TrajectoryBatch,
    change_loss,
    encode_segment_states,
    encode_segments,
    episode_segmentation,
    segment_elbo,
)
from sb3_secbad.belief.estimator import BELIEF_MODES, OnlineBeliefEstimator
from sb3_secbad.belief.segment_sources import SEGMENT_SOURCES, SegmentSource, get_segment_source
from sb3_secbad.belief.vae import BeliefVAE, ConditionalMLP, gaussian_log_likelihood

__all__ = [
    "BELIEF_MODES",
    "SEGMENT_SOURCES",
    "BeliefVAE",
    "ConditionalMLP",
    "OnlineBeliefEstimator",
    "SegmentSource",
    "TrajectoryBatch",
    "change_loss",
    "encode_segment_states",
    "encode_segments",
    "episode_segmentation",
    "gaussian_log_likelihood",
    "get_segment_source",
    "segment_elbo",
]
