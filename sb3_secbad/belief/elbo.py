"""The segment-restricted ELBO of SeCBAD (paper Eq. 2-4, appendix A), and VariBAD's as its special case.

For a batch of stored episodes and a segmentation of each (a bool mask of segment starts), one GRU
pass over each episode, with the hidden state reset at segment starts, gives q(c | the transitions of
the current segment so far) for every prefix. For up to ``n_elbo`` prefixes per episode,

    J_t = (N_t / n_t) * sum_{sampled i} [log p(s_i, r_{i-1} | s_{i-1}, a_{i-1}, c) + log p(x_i | c)]
          - kl_weight * KL(q_t || prior_t),        c ~ q_t (one reparameterised draw)

where the targets ``i`` are up to ``n_decode`` steps drawn without replacement from the ``N_t``
steps of the prefix's own segment (the whole segment, or with ``decode_future=False`` only its steps
up to ``t``, Eq. 3 as written), and ``prior_t`` is the previous step's posterior inside a segment and
N(0, I) at a segment start. The loss is the mean of ``-J_t`` over the drawn prefixes.

VariBAD is the segmentation with one segment per episode: the same lines decode the whole episode
from every prefix with the KL to the previous posterior.

DynaMITE-RL (Liang et al., NeurIPS 2024) is the true segmentation (its sessions) with three changes,
each an argument: the encoder runs over the whole episode without a reset at session starts
(``reset_encoder=False``: session ends are not observed when acting), the KL target at a session
start is the session prior ``p(c_i | c_{i-1})`` of the previous session's final belief instead of
N(0, I) (``session_prior=True``, its prior latent conditioning), and a consistency term
(``consistency_weight``) penalises a belief that moves away from its session's final belief,

    C_t = max(0, KL(q_t || sg[q_end(t)]) - KL(q_{t-1} || sg[q_end(t)])),   t not a session start,

``sg`` the stop-gradient (the final belief is the target, not pulled towards the earlier ones).
Decoding only the prefix's own session (its session reconstruction masking) is this module's
segment-restricted reconstruction itself. With ``decode_current=True`` each prefix
decodes only its own step ``t`` (``N_t = n_t = 1``): with one segment per episode, the paper's
"one-step VariBAD" stand-in for the Markovian-context family (FANS-RL).
"""

from dataclasses import dataclass
from typing import Dict, Optional

import torch

from sb3_secbad.belief.vae import BeliefVAE


@dataclass
class TrajectoryBatch:
    """A batch of episodes, padded to ``T`` steps. Row ``k`` holds step ``k + 1``.

    :param obs: ``(B, T, obs_dim)`` states s_1..s_T
    :param actions: ``(B, T, action_dim)`` the action taken at each state (the last row unused)
    :param rewards: ``(B, T)`` the reward of each action
    :param contexts: ``(B, T, context_dim)`` observable contexts x_t, or ``None``
    :param episode_length: ``(B,)`` number of valid rows
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    contexts: Optional[torch.Tensor]
    episode_length: torch.Tensor

    def __post_init__(self) -> None:
        batch, steps = self.obs.shape[:2]
        for name, value, shape in (
            ("actions", self.actions, (batch, steps)),
            ("rewards", self.rewards, (batch, steps)),
            ("episode_length", self.episode_length, (batch,)),
        ):
            if tuple(value.shape[: len(shape)]) != shape:
                raise ValueError(f"{name}: expected leading shape {shape}, got {tuple(value.shape)}")
        if self.contexts is not None and tuple(self.contexts.shape[:2]) != (batch, steps):
            raise ValueError(f"contexts: expected leading shape {(batch, steps)}, got {tuple(self.contexts.shape)}")


def episode_segmentation(batch: TrajectoryBatch) -> torch.Tensor:
    """VariBAD's segmentation: one segment per episode. ``(B, T)`` bool."""
    starts = torch.zeros(batch.rewards.shape, dtype=torch.bool, device=batch.rewards.device)
    starts[:, 0] = True
    return starts


def encode_segment_states(vae: BeliefVAE, batch: TrajectoryBatch, segment_start: torch.Tensor):
    """The encoder state of every prefix: the GRU over each segment's transitions from the initial state.

    Segments are independent sequences once the hidden state is reset at their starts, so all the
    segments of the batch run as one padded batch through ``nn.GRU`` (one fused call instead of a
    Python loop over steps).

    :return: ``hidden`` ``(B, T, H)`` after each prefix (the initial state where it has no
        transition) and ``count`` ``(B, T)``, the number of transitions of the prefix's segment so
        far (0 on the episode's first row)
    """
    n_episodes, n_steps = batch.rewards.shape
    device = batch.rewards.device
    starts = segment_start.clone()
    starts[:, 0] = True
    # row k >= 1 -> k - 1
    gru_input = vae.embed(batch.obs[:, 1:], batch.actions[:, :-1], batch.rewards[:, :-1], batch.obs[:, :-1])
    rows = torch.arange(n_steps, device=device).expand(n_episodes, -1)
    begin = torch.cummax(torch.where(starts, rows, 0), dim=1).values
    segment = torch.cumsum(starts.long().flatten(), dim=0).reshape(n_episodes, n_steps) - 1
    # position of row k's transition in its segment's input sequence (the first row has none)
    position = rows - begin.clamp(min=1)
    has_input = rows > 0
    count = torch.where(has_input, position + 1, 0).float()
    n_segments = int(segment.max()) + 1
    length = int(position[has_input].max()) + 1 if n_steps > 1 else 1
    padded = gru_input.new_zeros(n_segments, length, gru_input.shape[-1])
    episodes = torch.arange(n_episodes, device=device).unsqueeze(1).expand(-1, n_steps)
    padded[segment[has_input], position[has_input]] = gru_input[episodes[has_input], rows[has_input] - 1]
    output = vae.encode_sequences(padded)
    hidden = vae.initial_hidden(n_episodes, n_steps).clone()
    hidden[has_input] = output[segment[has_input], position[has_input]]
    return hidden, count


def encode_segments(vae: BeliefVAE, batch: TrajectoryBatch, segment_start: torch.Tensor):
    """q for every prefix (:func:`encode_segment_states`, then the latent heads).

    :return: ``mean, logvar`` ``(B, T, latent_dim)`` of q for every prefix and ``count`` ``(B, T)``
    """
    hidden, count = encode_segment_states(vae, batch, segment_start)
    mean, logvar = vae.latent_params(hidden, count)
    return mean, logvar, count


def change_loss(
    vae: BeliefVAE,
    batch: TrajectoryBatch,
    segment_start: torch.Tensor,
    train_encoder: bool = True,
    reset_encoder: bool = True,
) -> Dict[str, torch.Tensor]:
    """The change head's loss: binary cross-entropy of "row ``t`` starts a segment" for every row
    with a transition, from the encoder state of the segment that holds row ``t - 1`` (under the
    true segmentation ``segment_start``; with ``reset_encoder=False``, of the episode so far, as
    DynaMITE-RL's session-termination prediction reads it) and the transition that arrives at row ``t``.

    :param vae: the belief model (with a change head)
    :param batch: the episodes
    :param segment_start: ``(B, T)`` bool, the true segment starts (``info["segment_start"]``)
    :param train_encoder: let the gradient reach the encoder; False: the encoder runs without
        gradient (a step that trains the head alone, at a fraction of the cost)
    :param reset_encoder: the encoder restarts at each true segment start (False: one pass over
        the episode)
    :return: ``loss`` (the mean cross-entropy), ``rate`` (the fraction of starts among the scored
        rows) and ``predicted_rate`` (the head's mean probability there)
    """
    encoding_start = segment_start if reset_encoder else episode_segmentation(batch)
    with torch.set_grad_enabled(train_encoder and torch.is_grad_enabled()):
        hidden, count = encode_segment_states(vae, batch, encoding_start)
    n_steps = segment_start.shape[1]
    rows = torch.arange(1, n_steps, device=segment_start.device)
    valid = rows.unsqueeze(0) < batch.episode_length.unsqueeze(1)  # (B, T - 1): rows 1..T-1
    logit = vae.change_logit(
        batch.obs[:, :-1], batch.actions[:, :-1], batch.rewards[:, :-1], batch.obs[:, 1:], hidden[:, :-1], count[:, :-1]
    )
    label = segment_start[:, 1:].float()
    weight = valid.float()
    n_rows = weight.sum().clamp(min=1.0)
    cross_entropy = torch.nn.functional.binary_cross_entropy_with_logits(logit, label, reduction="none")
    return {
        "loss": (cross_entropy * weight).sum() / n_rows,
        "rate": (label * weight).sum() / n_rows,
        "predicted_rate": (torch.sigmoid(logit.detach()) * weight).sum() / n_rows,
    }


def _segment_bounds(segment_start: torch.Tensor, episode_length: torch.Tensor):
    """First and last row of the segment of every row: ``(B, T)`` long each."""
    n_episodes, n_steps = segment_start.shape
    rows = torch.arange(n_steps, device=segment_start.device).expand(n_episodes, -1)
    begin = torch.cummax(torch.where(segment_start, rows, 0), dim=1).values
    # the next start after each row, scanning from the right
    next_start = torch.where(segment_start, rows, n_steps).flip(1)
    next_start = torch.cummin(next_start, dim=1).values.flip(1)
    following = torch.cat([next_start[:, 1:], torch.full_like(next_start[:, :1], n_steps)], dim=1)
    end = torch.minimum(following, episode_length.unsqueeze(1)) - 1
    return begin, end


def _kl_diagonal(
    mean: torch.Tensor, logvar: torch.Tensor, prior_mean: torch.Tensor, prior_logvar: torch.Tensor
) -> torch.Tensor:
    """KL(N(mean, e^logvar) || N(prior_mean, e^prior_logvar)), summed over the last dimension."""
    return 0.5 * (prior_logvar - logvar + (logvar.exp() + (mean - prior_mean) ** 2) / prior_logvar.exp() - 1.0).sum(dim=-1)


def _draw_without_replacement(valid: torch.Tensor, n_draws: int, generator: Optional[torch.Generator]):
    """Up to ``n_draws`` indices of True entries of ``valid (..., N)``, uniformly without replacement.

    :return: indices ``(..., min(n_draws, N))`` and their validity mask
    """
    keys = torch.rand(valid.shape, generator=generator, device=valid.device)
    keys = torch.where(valid, keys, -1.0)
    keys, index = torch.topk(keys, min(n_draws, valid.shape[-1]), dim=-1)
    return index, keys >= 0


def segment_elbo(
    vae: BeliefVAE,
    batch: TrajectoryBatch,
    segment_start: torch.Tensor,
    n_elbo: int = 50,
    n_decode: int = 50,
    kl_weight: float = 0.1,
    decode_future: bool = True,
    generator: Optional[torch.Generator] = None,
    decode_current: bool = False,
    reset_encoder: bool = True,
    session_prior: bool = False,
    consistency_weight: float = 0.0,
) -> Dict[str, torch.Tensor]:
    """Negative ELBO of SeCBAD (Eq. 2-4) over a batch of episodes and their segmentations
    (DynaMITE-RL's with the last three arguments, module docstring).

    :param vae: the belief model
    :param batch: the episodes
    :param segment_start: ``(B, T)`` bool, True where a segment starts (row 0 always is)
    :param n_elbo: prefixes per episode (drawn without replacement among those with a transition)
    :param n_decode: decoded steps per prefix (drawn without replacement from its segment)
    :param kl_weight: weight of the KL term
    :param decode_future: decode the whole segment (True) or only its steps up to the prefix
    :param decode_current: decode only the prefix's own step (overrides ``decode_future``)
    :param generator: torch generator for the draws
    :param reset_encoder: the encoder restarts at each segment start (False: one GRU pass over the
        episode, whose belief must forget a finished segment by itself)
    :param session_prior: the KL target at a segment start after the episode's first is the VAE's
        :meth:`~sb3_secbad.belief.BeliefVAE.session_prior` of the previous row's belief (False: N(0, I))
    :param consistency_weight: weight of the consistency term ``C_t`` (module docstring); 0: none
    :return: ``loss`` (to minimise) and its parts ``reconstruction`` (mean log likelihood of a
        prefix's segment, rescaled) with ``reward``, ``state``, ``context`` terms, ``kl`` and,
        with a consistency weight, ``consistency``
    """
    segment_start = segment_start.clone()
    segment_start[:, 0] = True
    n_episodes, n_steps = segment_start.shape
    device = batch.rewards.device
    encoding_start = segment_start if reset_encoder else episode_segmentation(batch)
    mean, logvar, count = encode_segments(vae, batch, encoding_start)
    begin, end = _segment_bounds(segment_start, batch.episode_length)
    rows = torch.arange(n_steps, device=device)
    episodes = torch.arange(n_episodes, device=device)

    in_episode = rows.unsqueeze(0) < batch.episode_length.unsqueeze(1)
    prefix, prefix_valid = _draw_without_replacement(in_episode & (count > 0), n_elbo, generator)  # (B, P)
    prefix_begin = torch.gather(begin, 1, prefix)
    prefix_end = torch.gather(end, 1, prefix) if decode_future else prefix
    in_segment = (rows >= prefix_begin.unsqueeze(-1)) & (rows <= prefix_end.unsqueeze(-1))  # (B, P, T)
    if decode_current:
        in_segment = rows == prefix.unsqueeze(-1)
    target, target_valid = _draw_without_replacement(in_segment, n_decode, generator)  # (B, P, D)
    target_valid = target_valid & prefix_valid.unsqueeze(-1)
    scale = in_segment.sum(dim=-1) / target_valid.sum(dim=-1).clamp(min=1)  # N_t / n_t

    q_mean = mean[episodes.unsqueeze(1), prefix]
    q_logvar = logvar[episodes.unsqueeze(1), prefix]
    noise = torch.randn(q_mean.shape, generator=generator, device=device)
    latent = (q_mean + torch.exp(0.5 * q_logvar) * noise).unsqueeze(2).expand(-1, -1, target.shape[-1], -1)  # (B, P, D, d)

    index = episodes.view(-1, 1, 1)
    has_transition = target_valid & (target > 0)
    previous = (target - 1).clamp(min=0)
    terms = {}
    prev_obs, action, obs = batch.obs[index, previous], batch.actions[index, previous], batch.obs[index, target]
    if vae.reward_decoder is not None:
        log_likelihood = vae.reward_log_likelihood(prev_obs, action, batch.rewards[index, previous], obs, latent)
        terms["reward"] = (log_likelihood * has_transition).sum(dim=-1)
    if vae.state_decoder is not None:
        log_likelihood = vae.state_log_likelihood(prev_obs, action, obs, latent)
        terms["state"] = (log_likelihood * has_transition).sum(dim=-1)
    if vae.context_decoder is not None and batch.contexts is not None:
        log_likelihood = vae.context_log_likelihood(batch.contexts[index, target], latent)
        terms["context"] = (log_likelihood * target_valid).sum(dim=-1)

    restart = torch.gather(segment_start, 1, prefix).unsqueeze(-1)
    previous_row = (prefix - 1).clamp(min=0)
    previous_mean = mean[episodes.unsqueeze(1), previous_row]
    previous_logvar = logvar[episodes.unsqueeze(1), previous_row]
    if session_prior:
        start_mean, start_logvar = vae.session_prior(previous_mean, previous_logvar)
    else:
        start_mean, start_logvar = torch.zeros_like(q_mean), torch.zeros_like(q_logvar)
    prior_mean = torch.where(restart, start_mean, previous_mean)
    prior_logvar = torch.where(restart, start_logvar, previous_logvar)
    kl = _kl_diagonal(q_mean, q_logvar, prior_mean, prior_logvar)

    weight = prefix_valid.float()
    n_prefixes = weight.sum().clamp(min=1.0)
    reconstruction = scale * sum(terms.values())
    objective = -reconstruction + kl_weight * kl
    result = {}
    if consistency_weight > 0:
        last_row = torch.gather(end, 1, prefix)
        final_mean = mean[episodes.unsqueeze(1), last_row].detach()
        final_logvar = logvar[episodes.unsqueeze(1), last_row].detach()
        growth = _kl_diagonal(q_mean, q_logvar, final_mean, final_logvar) - _kl_diagonal(
            previous_mean, previous_logvar, final_mean, final_logvar
        )
        consistency = torch.where(restart.squeeze(-1), 0.0, torch.relu(growth))
        objective = objective + consistency_weight * consistency
        result["consistency"] = (consistency * weight).sum() / n_prefixes
    result.update(
        {
            "loss": (objective * weight).sum() / n_prefixes,
            "reconstruction": (reconstruction * weight).sum() / n_prefixes,
            "kl": (kl * weight).sum() / n_prefixes,
        }
    )
    for name, value in terms.items():
        result[name] = (scale * value * weight).sum() / n_prefixes
    return result
