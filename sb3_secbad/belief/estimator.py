"""Online joint inference of the segment length and the latent context (paper Eq. 1, 5-8).

:class:`OnlineBeliefEstimator` keeps, for every environment, one encoder hidden state per candidate
segment length in the slot layout of :class:`~sb3_secbad.inference.SegmentLengthFilter`: slot ``j``
holds the GRU run over the transitions of the candidate segment, from the initial state, so a step
costs one batched GRU call over ``n_envs x (C + 1)`` candidates and nothing is re-encoded.

Each step (transition ``e_t = (s_{t-1}, a_{t-1}, r_{t-1}, s_t)``):

1. score ``e_t`` under every candidate (Eq. 6): ``log mean_k p(s_t, r_{t-1} | s_{t-1}, a_{t-1}, c_k)``
   with ``c_k`` drawn from the candidate's belief (the new-segment candidate: the prior N(0, I));
   the same standard-normal draws serve every candidate of an environment, so the candidates are
   compared on common random numbers;
2. update ``p(G_t | tau_1:t)`` (Eq. 5, 7) with the filter;
3. advance every candidate's GRU state with ``e_t`` and keep the slots the filter kept.

The step indexing matches the environments: an episode's first step (``episode_start``) carries no
transition and has ``G = 1``; the segment of step ``t`` owns the transition that arrives at ``t``.

With a change head (``BeliefVAE(change_head=True)``, not in the paper), step 2 of the trajectory
source splits each candidate's mass by the head instead of by the prior hazard and Eq. 6's ratio:
for slot ``j`` (segment length ``k``, log posterior ``pi_j``), with Eq. 6's scores ``L_new`` (the
new segment) and ``L_j`` (slot ``j`` grown) and the head's ``q_j = p(e_t starts a segment | slot j's
state, e_t)``,

    M_j                    = H(k) L_new + (1 - H(k)) L_j          (how well slot j explains e_t)
    p(G_t = 1,     ...)   ~ sum_j pi_j M_j q_j
    p(G_t = k + 1, ...)   ~       pi_j M_j (1 - q_j).

Where ``q_j`` equals Eq. 6's own change probability ``H(k) L_new / M_j`` this is the plain filter;
the head replaces that ratio, whose new-segment term scores under the broad prior, by a prediction
trained on the true segment starts (``change_evidence=False`` turns it off). With
``change_likelihood_weight=beta > 0`` the head's log-odds also get ``beta`` times Eq. 6's log
likelihood ratio, ``logit q_j = head_j + beta (log L_new - log L_j)``: a product of the two experts
(the right one, ``beta = 1``, if what the head reads of ``e_t`` told nothing that Eq. 6 does; a
tempered one below), 0 the head alone.

With a codebook (``codebook``, not in the paper), step 1 is exact under the decoder: the latent
takes one of ``K`` values ``c_1 .. c_K`` with a uniform prior (the settled beliefs of the model's own
episodes, :func:`~sb3_secbad.ppo.codebook.collect_codebook`), each candidate ``j`` keeps its
segment's log likelihood of each, ``S_jk = sum_{e in segment j} log p(e | c_k)``, and scores

    log p(e_t | candidate j) = log sum_k softmax(S_j)_k p(e_t | c_k)

(the new-segment candidate: the uniform prior), the filter of
:class:`~sb3_secbad.inference.CategoricalSegmentModel` with the decoder as the likelihood. One
decoder call over ``n_envs x K`` per step, whatever the number of candidates. The codebook changes
the scores only: the policy still sees the encoder's belief of the chosen slot.

The segment source (:mod:`sb3_secbad.belief.segment_sources`) decides what drives step 2: the
VAE's predictive above (``"trajectory"``, as at test time), a conjugate Gaussian model of the
observable context (``"context"``), the true segmentation (``"oracle"``) or one segment per episode
(``"episode"``, VariBAD; ``"one_step"``, FANS' stand-in, is the same in the rollouts; ``"session"``,
DynaMITE-RL's, too, with the change head predicting where a session ends: G*_t is the number of
steps since, :meth:`OnlineBeliefEstimator.track_session_end`).

Beliefs (``belief(mode)``): ``"map"`` (the slot of the most probable G_t, G*; the paper's text uses
G* for the belief the policy sees, and evaluation here uses it), ``"sample"`` (G_t drawn from the
posterior; our default for collecting training data, not the paper's), ``"mixture"`` (mean and
variance of the mixture of Eq. 8, moment matched; what the paper's Algorithm 1 collects data with).
"""

import math
from typing import Optional, Tuple, Union

import numpy as np
import torch
from torch import nn

from sb3_secbad.belief.segment_sources import SegmentSource, get_segment_source
from sb3_secbad.belief.vae import BeliefVAE
from sb3_secbad.inference import CategoricalSegmentModel, SegmentLengthFilter
from sb3_secbad.inference.hazards import HazardLike
from sb3_secbad.validation import check_non_negative, check_positive_array, check_positive_int, check_probability

BELIEF_MODES = ("map", "sample", "mixture")


def check_codebook(codebook, latent_dim: int) -> torch.Tensor:
    """A codebook as a float32 ``(K, latent_dim)`` tensor of finite latents (one line naming the
    argument otherwise)."""
    values = torch.as_tensor(np.asarray(codebook, dtype=np.float32))
    if values.ndim != 2 or values.shape[0] < 1 or values.shape[1] != latent_dim:
        shape = tuple(values.shape)
        raise ValueError(f"codebook: expected a (K, {latent_dim}) array of latents with K >= 1, got shape {shape}")
    if not bool(torch.isfinite(values).all()):
        raise ValueError("codebook: expected finite latents, got NaN or inf")
    return values


class OnlineBeliefEstimator:
    """Batched online estimator of p(G_t | data) and of the belief q(c | current segment).

    :param vae: the belief model
    :param n_envs: number of environments
    :param hazard: segment-length prior
    :param max_segment_length: candidates longer than this are dropped
    :param top_k: keep only the ``top_k`` most probable candidates
    :param n_samples: latent draws per candidate for scoring a transition
    :param segment_source: a source of :data:`~sb3_secbad.belief.segment_sources.SEGMENT_SOURCES`, by
        name or as the object
    :param context_prior: ``(prior_mean, prior_std, noise_std)`` of the ``"context"`` source's
        conjugate model (floats or per-dimension arrays)
    :param likelihood_temperature: power ``tau`` of the ``"trajectory"`` source's likelihood,
        ``p(G_t | tau_1:t) ~ prior x predictive^tau``: 1 is Eq. 6 itself; below 1 each step counts
        as less evidence (for residuals that are correlated across steps, which Eq. 6 takes as
        independent)
    :param change_evidence: with a VAE that has a change head, the trajectory source splits each
        candidate's mass by it (see the module docstring); False: Eq. 6 alone
    :param change_likelihood_weight: ``beta >= 0``, weight of Eq. 6's log likelihood ratio (new
        segment against slot ``j`` grown) added to the change head's log-odds (module docstring); 0:
        the head alone
    :param codebook: ``(K, latent_dim)`` latents: the ``"trajectory"`` source scores each
        candidate by the exact predictive of its segment under the decoder with a uniform prior on
        these latents (module docstring) instead of Eq. 6's draws from the encoder's belief;
        ``None``: Eq. 6
    :param noise_scale: factor on the decoders' std (Student-t: scale) in the ``"trajectory"``
        source's scores (Eq. 6 or the codebook's), a float or one per environment (``(n_envs,)``,
        for comparing scales side by side); 1: the noise as trained
        (:func:`~sb3_secbad.ppo.codebook.fit_noise_scale` picks one by the evidence)
    :param hold_margin: the MAP reading (``map_length`` and the ``"map"`` belief) holds the current
        segment's start, ``G*_t = G*_{t-1} + 1``, until the most probable length is more probable
        than the held one by more than this many nats (or the held length has no mass), then takes
        the most probable: the rule of :func:`~sb3_secbad.inference.held_map_length` online, read
        from the same posterior; 0: the plain MAP (sources that predict sessions ignore it)
    :param placement_margin: where the MAP reading switches, it takes the longest length within
        this many nats of the most probable (the earliest of nearly tied starts), the rule of
        :func:`~sb3_secbad.inference.held_map_length`'s ``placement_margin``; 0: the most probable
    """

    def __init__(
        self,
        vae: BeliefVAE,
        n_envs: int,
        hazard: HazardLike,
        max_segment_length: Optional[int] = 200,
        top_k: Optional[int] = None,
        n_samples: int = 4,
        segment_source: Union[str, SegmentSource] = "trajectory",
        context_prior: Optional[Tuple] = None,
        likelihood_temperature: float = 1.0,
        change_evidence: bool = True,
        change_likelihood_weight: float = 0.0,
        codebook: Optional[torch.Tensor] = None,
        noise_scale: Union[float, np.ndarray] = 1.0,
        hold_margin: float = 0.0,
        placement_margin: float = 0.0,
    ):
        self.source = get_segment_source(segment_source)
        self.vae = vae
        self.n_envs = check_positive_int("n_envs", n_envs)
        scales = check_positive_array("noise_scale", noise_scale, self.n_envs)
        #: ``(n_envs,)`` factors on the decoders' std in the scores; ``None`` where all are 1
        self.noise_scale: Optional[torch.Tensor] = (
            None if bool((scales == 1.0).all()) else torch.as_tensor(scales, dtype=torch.float32, device=vae.device)
        )
        self.n_samples = check_positive_int("n_samples", n_samples)
        self.likelihood_temperature = check_probability("likelihood_temperature", likelihood_temperature)
        self.change_evidence = bool(change_evidence) and self.source.scores_transitions and vae.change_decoder is not None
        self.change_likelihood_weight = check_non_negative("change_likelihood_weight", change_likelihood_weight)
        device = vae.device
        hazard, max_segment_length, top_k = self.source.filter_settings(hazard, max_segment_length, top_k)
        self.filter = SegmentLengthFilter(n_envs, hazard, max_segment_length, top_k, device=device, dtype=torch.float32)
        self.context_model = self.source.context_model(self.filter, context_prior, vae.context_dim)
        #: the codebook's latents and each slot's evidence for each of them (trajectory source only)
        self.codebook: Optional[torch.Tensor] = None
        self.codebook_model: Optional[CategoricalSegmentModel] = None
        if codebook is not None and self.source.scores_transitions:
            self.codebook = check_codebook(codebook, vae.latent_dim).to(device)
            self.codebook_model = CategoricalSegmentModel(self.filter, torch.zeros(self.codebook.shape[0]))
        #: this step's ``(n_envs, K)`` log likelihood of each latent of the codebook, for its evidence
        self._code_log_likelihood: Optional[torch.Tensor] = None
        capacity = self.filter.capacity
        self.hidden = vae.initial_hidden(n_envs, capacity)
        self.count = torch.zeros(n_envs, capacity, device=device)
        #: first row of each env in the flattened candidate states, and in the flattened slots
        self._row_offsets = torch.arange(n_envs, device=device).unsqueeze(1) * (capacity + 1)
        self._slot_offsets = torch.arange(n_envs, device=device) * capacity
        self._slot_params: Optional[Tuple[torch.Tensor, torch.Tensor]] = None
        if self.source.predicts_sessions and vae.change_decoder is None:
            raise ValueError(
                f"segment_source={self.source.name!r}: session ends are predicted by the change head, "
                "and this VAE has none (BeliefVAE(change_head=True))"
            )
        #: ``(n_envs,)`` steps since the last predicted session end (sources that predict sessions)
        self.session_length = torch.ones(n_envs, dtype=torch.long, device=device)
        self.hold_margin = check_non_negative("hold_margin", hold_margin)
        self.placement_margin = check_non_negative("placement_margin", placement_margin)
        #: ``(n_envs,)`` the held reading's slot and length (:attr:`holds`)
        self._held_slot = torch.zeros(n_envs, dtype=torch.long, device=device)
        self._held_length = torch.zeros(n_envs, dtype=torch.long, device=device)

    @property
    def device(self) -> torch.device:
        return self.hidden.device

    @property
    def holds(self) -> bool:
        """Whether the MAP reading is the held one (:meth:`_hold`) rather than the posterior's argmax."""
        return self.hold_margin > 0 or self.placement_margin > 0

    @property
    def segment_source(self) -> str:
        """The name of the segment source."""
        return self.source.name

    def _candidates(self) -> Tuple[torch.Tensor, torch.Tensor]:
        hidden = torch.cat([self.vae.initial_hidden(self.n_envs, 1), self.hidden], dim=1)
        count = torch.cat([torch.zeros_like(self.count[:, :1]), self.count], dim=1)
        return hidden, count

    @torch.no_grad()
    def transition_log_predictive(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        generator: Optional[torch.Generator] = None,
        candidates: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
    ) -> torch.Tensor:
        """Eq. 6: ``log E_{c ~ belief}[p(s_t, r_{t-1} | s_{t-1}, a_{t-1}, c)]`` for every candidate,
        a Monte-Carlo average over ``n_samples`` draws, in log space; with a codebook, the exact
        predictive of each candidate's segment over the codebook's latents.

        :param candidates: the ``(hidden, count)`` of the ``C + 1`` candidates, if already built
        :return: ``(n_envs, C + 1)``, column 0 the new-segment candidate (prior N(0, I))
        """
        if self.codebook_model is not None:
            latent = self.codebook.expand(self.n_envs, -1, -1)
            self._code_log_likelihood = self.vae.transition_log_likelihood(
                prev_obs, action, reward, obs, latent, self.noise_scale
            )
            return self.codebook_model.log_predictive(self._code_log_likelihood)
        hidden, count = self._candidates() if candidates is None else candidates
        mean, logvar = self.vae.latent_params(hidden, count)
        noise = torch.randn(self.n_envs, 1, self.n_samples, self.vae.latent_dim, device=self.device, generator=generator)
        latent = mean.unsqueeze(2) + torch.exp(0.5 * logvar).unsqueeze(2) * noise
        log_likelihood = self.vae.transition_log_likelihood(prev_obs, action, reward, obs, latent, self.noise_scale)
        return torch.logsumexp(log_likelihood, dim=-1) - math.log(self.n_samples)

    @torch.no_grad()
    def change_log_hazards(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        log_likelihood: torch.Tensor,
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """The change head's split of each slot's mass (module docstring): ``log(M_j q_j)`` and
        ``log(M_j (1 - q_j))``, ``(n_envs, C)`` each, for :meth:`SegmentLengthFilter.step`; the
        prior's zeros (a cap on the length, a length that cannot end) are kept.

        :param log_likelihood: ``(n_envs, C + 1)`` Eq. 6's scores of this step's candidates
        """
        log_hazard, log_survive = (value.expand(self.n_envs, -1) for value in self.filter.slot_log_hazards())
        log_marginal = torch.logaddexp(log_hazard + log_likelihood[:, :1], log_survive + log_likelihood[:, 1:])
        logit = self.vae.change_logit(prev_obs, action, reward, obs, self.hidden, self.count)
        if self.change_likelihood_weight > 0:
            logit = logit + self.change_likelihood_weight * (log_likelihood[:, :1] - log_likelihood[:, 1:])
        log_change = nn.functional.logsigmoid(logit) + log_marginal
        log_grow = nn.functional.logsigmoid(-logit) + log_marginal
        return (
            torch.where(torch.isfinite(log_hazard), log_change, -torch.inf),
            torch.where(torch.isfinite(log_survive), log_grow, -torch.inf),
        )

    @torch.no_grad()
    def track_session_end(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        episode_start: torch.Tensor,
    ) -> None:
        """DynaMITE-RL's session-termination prediction for the one candidate (the episode so far,
        before the transition): a session ends where the change head's probability exceeds 1/2,
        and :attr:`session_length` (what :meth:`map_length` returns) restarts at 1 there and at
        episode starts."""
        logit = self.vae.change_logit(prev_obs, action, reward, obs, self.hidden[:, 0], self.count[:, 0])
        ended = episode_start | (logit > 0.0)  # probability above 1/2
        self.session_length = torch.where(ended, 1, self.session_length + 1)

    @torch.no_grad()
    def step(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        episode_start: Optional[torch.Tensor] = None,
        context: Optional[torch.Tensor] = None,
        segment_start: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> None:
        """Absorb one step of every environment.

        :param prev_obs: ``(n_envs, obs_dim)`` s_{t-1} (ignored where ``episode_start``)
        :param action: ``(n_envs, action_dim)`` a_{t-1} (ignored where ``episode_start``)
        :param reward: ``(n_envs,)`` r_{t-1} (ignored where ``episode_start``)
        :param obs: ``(n_envs, obs_dim)`` s_t
        :param episode_start: bool ``(n_envs,)``, True where ``obs`` is an episode's first observation
        :param context: ``(n_envs, context_dim)`` x_t, needed by the ``"context"`` source
        :param segment_start: bool ``(n_envs,)`` true segment starts, needed by the ``"oracle"`` source
        :param generator: torch generator for the latent draws
        """
        # the candidates' states before e_t: scored (trajectory source), then advanced with e_t
        candidates = self._candidates()
        if episode_start is None:
            episode_start = torch.zeros(self.n_envs, dtype=torch.bool, device=self.device)
        episode_start = torch.as_tensor(episode_start, device=self.device).bool()
        keep_index = self.source.update(
            self, candidates, prev_obs, action, reward, obs, episode_start, context, segment_start, generator
        )
        if self.codebook_model is not None:
            # an episode's first step carries no transition: no evidence
            code_log_likelihood = torch.where(episode_start.unsqueeze(1), 0.0, self._code_log_likelihood)
            self.codebook_model.absorb(code_log_likelihood, keep_index)
            self._code_log_likelihood = None
        hidden, count = candidates
        gru_input = self.vae.embed(obs, action, reward, prev_obs).unsqueeze(1)
        hidden = self.vae.advance(hidden, gru_input)
        count = count + 1.0
        if bool(episode_start.any()):
            # an episode's first step carries no transition: its only candidate is an empty segment
            rows = episode_start
            hidden[rows, 0] = 0.0
            count[rows, 0] = 0.0
        # the kept rows of the flattened (n_envs * (C + 1), H) states: index_select copies whole
        # rows, ten times cheaper on CPU than a gather with an expanded (n, C, H) index
        rows = (keep_index + self._row_offsets).reshape(-1)
        self.hidden = (
            hidden.reshape(-1, self.vae.hidden_size).index_select(0, rows).view(self.n_envs, -1, self.vae.hidden_size)
        )
        self.count = torch.gather(count, 1, keep_index)
        self._slot_params = None
        if self.holds:
            self._hold(torch.ones(self.n_envs, dtype=torch.bool, device=self.device))

    def _hold(self, envs: torch.Tensor) -> None:
        """Advance the held reading of the masked ``envs`` by this step's posterior (``hold_margin``,
        ``placement_margin``)."""
        log_posterior, lengths = self.filter.log_posterior, self.filter.lengths
        top, best = log_posterior.max(dim=1)
        if self.placement_margin > 0:
            # the longest length within the placement margin of the most probable
            within = log_posterior >= (top - self.placement_margin).unsqueeze(1)
            best = torch.where(within, lengths, -1).argmax(dim=1)
        # the slot that grew the held segment by one step, if the filter kept it
        grown = torch.where(lengths == (self._held_length + 1).unsqueeze(1), log_posterior, -torch.inf)
        held_log, held_slot = grown.max(dim=1)
        margin = top - held_log
        slot = torch.where(torch.isfinite(held_log) & (margin <= self.hold_margin), held_slot, best)
        self._held_slot = torch.where(envs, slot, self._held_slot)
        self._held_length = torch.where(envs, torch.gather(lengths, 1, slot.unsqueeze(1)).squeeze(1), self._held_length)

    @torch.no_grad()
    def restart(self, mask: torch.Tensor, context: Optional[torch.Tensor] = None) -> None:
        """Start new episodes in the masked environments, as :meth:`step` with ``episode_start`` does
        for their first observation, without advancing the other environments.

        :param mask: bool ``(n_envs,)``
        :param context: ``(n_envs, context_dim)`` x_1 of the new episodes (``"context"`` source)
        """
        mask = torch.as_tensor(mask, device=self.device).bool()
        self.filter.reset(mask, pending=False)
        rows = mask.unsqueeze(1)
        self.hidden = torch.where(rows.unsqueeze(-1), 0.0, self.hidden)
        self.count = torch.where(rows, 0.0, self.count)
        self.session_length = torch.where(mask, 1, self.session_length)
        self.source.restart(self, mask, context)
        if self.codebook_model is not None:
            self.codebook_model.restart(mask)
        self._slot_params = None
        if self.holds:
            # a new episode holds nothing: its reading starts from the reset posterior
            self._held_length = torch.where(mask, 0, self._held_length)
            self._hold(mask)

    def slot_params(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(n_envs, C, latent_dim)`` mean and log-variance of every slot's belief."""
        if self._slot_params is None:
            with torch.no_grad():
                self._slot_params = self.vae.latent_params(self.hidden, self.count)
        return self._slot_params

    def belief(self, mode: str = "map", generator: Optional[torch.Generator] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """The belief the policy sees: ``(mean, logvar)``, each ``(n_envs, latent_dim)``.

        :param mode: ``"map"``, ``"sample"`` or ``"mixture"`` (see the module docstring)
        :param generator: torch generator for ``"sample"``
        """
        if mode == "mixture":
            mean, logvar = self.slot_params()
            weights = self.filter.posterior.unsqueeze(-1)
            mixture_mean = (weights * mean).sum(dim=1)
            second_moment = (weights * (logvar.exp() + mean**2)).sum(dim=1)
            variance = (second_moment - mixture_mean**2).clamp(min=1e-12)
            return mixture_mean, variance.log()
        if mode == "map":
            slot = self._held_slot if self.holds else self.filter.log_posterior.argmax(dim=1)
        elif mode == "sample":
            if self.source.given:
                # one slot, certain: no draw (the generator's stream is left to the other draws)
                slot = torch.zeros(self.n_envs, dtype=torch.long, device=self.device)
            else:
                slot = torch.multinomial(self.filter.posterior, 1, generator=generator).squeeze(1)
        else:
            raise ValueError(f"mode: expected one of {list(BELIEF_MODES)}, got {mode!r}")
        # the heads run on the chosen slot only, picked as whole rows of the flattened states
        flat = slot + self._slot_offsets
        hidden = self.hidden.reshape(-1, self.vae.hidden_size).index_select(0, flat)
        with torch.no_grad():
            return self.vae.latent_params(hidden, self.count.reshape(-1).index_select(0, flat))

    def map_length(self) -> torch.Tensor:
        """``(n_envs,)`` G*_t (held with ``hold_margin``; with a source that predicts sessions: the
        predicted session's length)."""
        if self.source.predicts_sessions:
            return self.session_length
        return self._held_length if self.holds else self.filter.map_length()

    def posterior_entropy(self) -> torch.Tensor:
        """``(n_envs,)`` entropy of p(G_t | data) in nats."""
        return self.filter.entropy()

    def dense_posterior(self, max_length: int) -> np.ndarray:
        """``(n_envs, max_length)`` p(G_t = g | data) as float64 numpy."""
        return self.filter.as_numpy(max_length)

    def posterior_slots(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """The posterior as the filter keeps it: ``(n_envs, C)`` slot lengths (0: empty slot) and
        their probabilities p(G_t = length | data)."""
        return self.filter.lengths, self.filter.posterior

    @property
    def hazard(self):
        """The segment-length prior of the posterior (a :class:`~sb3_secbad.inference.Hazard`)."""
        return self.filter.hazard

    @property
    def max_segment_length(self) -> Optional[int]:
        """The cap on candidate lengths (``None``: none)."""
        return self.filter.max_segment_length

    @property
    def longest_possible(self) -> int:
        """A bound on every candidate length now: the longest episode in progress (at most the cap)."""
        return self.filter.longest_possible
