"""FIFO store of recent complete episodes for the VAE update."""

from collections import deque
from dataclasses import dataclass
from typing import Deque, Optional, Sequence

import numpy as np
import torch

from sb3_secbad.belief import TrajectoryBatch
from sb3_secbad.validation import check_positive_int


@dataclass
class EpisodeRecord:
    """One episode, row ``k`` = step ``k + 1``.

    :param obs: ``(T, obs_dim)`` states
    :param actions: ``(T, action_dim)`` executed actions (clipped, one-hot if discrete); last row 0
    :param rewards: ``(T,)`` rewards of those actions; last row 0
    :param contexts: ``(T, context_dim)`` ``info["context"]``
    :param segment_start: ``(T,)`` ``info["segment_start"]``
    :param segmentation: ``(K, T)`` segmentations drawn from the rollout's posteriors (or ``None``)
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    contexts: np.ndarray
    segment_start: np.ndarray
    segmentation: Optional[np.ndarray] = None

    @property
    def length(self) -> int:
        return self.obs.shape[0]


class EpisodeBuffer:
    """The most recent ``capacity`` episodes; memory is bounded by ``capacity`` episodes.

    :param capacity: number of episodes kept
    """

    def __init__(self, capacity: int):
        self.capacity = check_positive_int("vae_buffer_size", capacity)
        self.episodes: Deque[EpisodeRecord] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self.episodes)

    def add(self, episode: EpisodeRecord) -> None:
        self.episodes.append(episode)

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device):
        """Draw ``batch_size`` episodes (without replacement when possible), padded to the longest.

        :return: the :class:`~sb3_secbad.belief.TrajectoryBatch`, the true segment starts and one of
            each episode's stored segmentations (``(B, T)`` bool tensors; the latter ``None`` if not stored)
        """
        count = len(self.episodes)
        index = rng.choice(count, size=batch_size, replace=count < batch_size)
        chosen = [self.episodes[i] for i in index]
        batch, segment_start = self.batch(chosen, device)
        segmentation = None
        if all(e.segmentation is not None for e in chosen):
            steps = batch.rewards.shape[1]
            draws = [e.segmentation[rng.integers(e.segmentation.shape[0])] for e in chosen]
            segmentation = torch.as_tensor(np.stack([_pad(d, steps) for d in draws]), dtype=torch.bool, device=device)
        return batch, segment_start, segmentation

    @staticmethod
    def batch(episodes: Sequence[EpisodeRecord], device: torch.device):
        """``episodes`` as one batch, padded to the longest.

        :return: the :class:`~sb3_secbad.belief.TrajectoryBatch` and the true segment starts ``(B, T)``
        """
        steps = max(episode.length for episode in episodes)

        def stack(name: str, dtype=torch.float32) -> torch.Tensor:
            return torch.as_tensor(np.stack([_pad(getattr(e, name), steps) for e in episodes]), dtype=dtype, device=device)

        batch = TrajectoryBatch(
            obs=stack("obs"),
            actions=stack("actions"),
            rewards=stack("rewards"),
            contexts=stack("contexts"),
            episode_length=torch.as_tensor([e.length for e in episodes], device=device),
        )
        return batch, stack("segment_start", torch.bool)


def _pad(values: np.ndarray, steps: int) -> np.ndarray:
    """``values`` with zero rows appended up to ``steps`` rows."""
    return np.pad(values, [(0, steps - values.shape[0])] + [(0, 0)] * (values.ndim - 1))
