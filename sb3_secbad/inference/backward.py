"""Drawing whole segmentations from filtered segment-length posteriors (backward sampling).

Given the filtered posteriors ``P[t] = p(G_t | data_1:t)`` of one episode, a segmentation is drawn
from the exact joint posterior ``p(segmentation | data_1:T)``: draw ``G_T ~ P[T]``; the segment then
starts at ``s = T - G_T + 1``, so ``G_{s-1}`` is drawn from

    p(G_{s-1} = g | data_1:T, G_s = 1)  ∝  P[s - 1, g] * H(g)

(the data of later segments carry no information on earlier ones once a change at ``s`` is known),
and so on back to the episode's first step.

This is *our* choice for the segmentation that restricts the ELBO's encoder and decoders to one
segment (``SeCBADPPO`` with ``segment_source`` ``"context"`` or ``"trajectory"``): a whole,
consistent segmentation per stored episode. The paper instead draws a length g per step from the
filtered posterior p(G_t | data_1:t), which may give segmentations that no single path explains.
"""

from typing import Optional

import numpy as np
import torch

from sb3_secbad.inference.hazards import HazardLike, as_hazard


def sample_segmentation(
    posteriors: torch.Tensor,
    hazard: HazardLike,
    episode_length: Optional[torch.Tensor] = None,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """Draw one segmentation per episode from its filtered segment-length posteriors.

    :param posteriors: ``(T, n, L)`` with ``[t - 1, i, g - 1] = p(G_t = g | data_1:t)`` of episode ``i``
        (each episode starts at row 0, where ``G = 1``)
    :param hazard: the segment-length prior the posteriors were computed with
    :param episode_length: ``(n,)`` number of valid rows of each episode (default: ``T``)
    :param generator: torch generator for reproducible draws
    :return: bool ``(T, n)``, True on the first step of every segment (row 0 included)
    """
    if posteriors.ndim != 3:
        raise ValueError(f"posteriors: expected a (T, n, L) tensor, got shape {tuple(posteriors.shape)}")
    n_steps, n_episodes, width = posteriors.shape
    if episode_length is None:
        episode_length = torch.full((n_episodes,), n_steps, dtype=torch.long)
    episode_length = torch.as_tensor(episode_length, dtype=torch.long, device=posteriors.device)
    if episode_length.shape != (n_episodes,) or (episode_length < 1).any() or (episode_length > n_steps).any():
        raise ValueError(f"episode_length: expected ({n_episodes},) values in [1, {n_steps}], got {episode_length.tolist()}")
    log_h, _ = as_hazard(hazard).log_tables(width)
    hazard_values = torch.as_tensor(np.exp(log_h), dtype=posteriors.dtype, device=posteriors.device)
    lengths = torch.arange(1, width + 1, device=posteriors.device)
    episodes = torch.arange(n_episodes, device=posteriors.device)

    starts = torch.zeros(n_steps, n_episodes, dtype=torch.bool, device=posteriors.device)
    starts[0] = True
    current = episode_length - 1  # the row whose G is drawn next
    after_change = torch.zeros(n_episodes, dtype=torch.bool, device=posteriors.device)
    while bool((current >= 0).any()):
        active = current >= 0
        row = current.clamp(min=0)
        weights = posteriors[row, episodes]
        weights = torch.where(after_change.unsqueeze(1), weights * hazard_values, weights)
        # a segment cannot reach back before the episode's first step
        weights = weights * (lengths <= row.unsqueeze(1) + 1)
        weights = torch.where(active.unsqueeze(1), weights, torch.ones_like(weights))
        total = weights.sum(dim=1, keepdim=True)
        if bool((total[active] <= 0).any()):
            raise ValueError("posteriors: a row gives zero probability to every length allowed by the hazard")
        drawn = torch.multinomial(weights / total, 1, generator=generator).squeeze(1) + 1
        start = row - drawn + 1
        starts[start[active], episodes[active]] = True
        current = torch.where(active, start - 1, current)
        after_change = after_change | active
    return starts
