"""SeCBADPPO: PPO on the belief-augmented state, with the VAE update of SeCBAD (paper Alg. 1), and
VariBADPPO, the same code with one segment per episode.

Rollouts: the training env is wrapped in :class:`~sb3_secbad.ppo.belief_vec_env.BeliefVecEnv`
(the estimator runs under no_grad; the policy acts on (s_t, b_t)); complete episodes go to a FIFO
buffer. The training aids are layers of their own: the exploration bonus above it
(:mod:`~sb3_secbad.ppo.exploration`), the context guidance below it (:mod:`~sb3_secbad.ppo.guidance`).
``train()``: ``vae_updates`` Adam steps on the segment ELBO (its own optimizer, lr 1e-3),
the VAE's gradients cleared (``set_to_none``) so that PPO's gradient clipping never counts them,
then PPO's update.

Segment sources (``segment_source``, objects of :mod:`sb3_secbad.belief.segment_sources` that own
both the rollout belief's segmentation and the ELBO's): ``context`` (default, the paper's training
choice: p(G_t | x_1:t) from ``info["context"]``, exact for the conjugate Gaussian surrogate of the
context prior: the prior's mean and std, the env's noise std with a floor of
``context_noise_floor``; uniform and +-1 priors are not Gaussian, so it is an approximation there),
``oracle`` (``info["segment_start"]``, the authors' code) and ``trajectory`` (p(G_t | tau_1:t), as at
test time); VariBAD forces ``episode`` and FANS ``one_step``. Evaluation (``predict``) always uses
the trajectory posterior (VariBAD's and FANS' the whole episode).
"""

import os
import pathlib
import warnings
from typing import Any, ClassVar, Dict, List, Optional, Sequence, Tuple, Type, Union

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback, ConvertCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_secbad.belief import SegmentSource, change_loss, get_segment_source, segment_elbo
from sb3_secbad.belief.estimator import BELIEF_MODES, check_codebook
from sb3_secbad.belief.vae import DECODER_NOISE
from sb3_secbad.inference import ConstantHazard, effective_hazard, hazard_from_sampler, memoryless_hazard
from sb3_secbad.ppo.belief_vec_env import BeliefVecEnv
from sb3_secbad.ppo.buffers import EpisodeBuffer
from sb3_secbad.ppo.callbacks import RolloutBeliefCallback
from sb3_secbad.ppo.codebook import collect_codebook_and_episodes, fit_noise_scale
from sb3_secbad.ppo.exploration import ExplorationBonusVecEnv
from sb3_secbad.ppo.guidance import ContextGuidanceVecEnv
from sb3_secbad.ppo.policies import BELIEF_KEY, CONTEXT_HINT_KEY, SeCBADPolicy, check_observation_space
from sb3_secbad.ppo.settings import ResolvedSettings
from sb3_secbad.validation import check_count, check_non_negative, check_positive, check_positive_int, check_probability

TRAINING_SOURCES = ("context", "oracle", "trajectory")
#: the layers the algorithm puts over the training env for its rollouts (outermost first)
ROLLOUT_LAYERS = (ExplorationBonusVecEnv, BeliefVecEnv, ContextGuidanceVecEnv)
RolloutLayer = Union[ExplorationBonusVecEnv, BeliefVecEnv, ContextGuidanceVecEnv]
#: ``policy_kwargs`` keys only models saved before the settings were stored once (on the algorithm)
#: carry; such files are no longer read
_UNSTORED_POLICY_KEYS = ("vae_kwargs", "estimator_kwargs", "predict_belief", "predict_source", "normalize_states")
#: the attributes of models saved before what set-up derives was grouped in ``resolved``
_UNGROUPED_SETTING_KEYS = ("segment_hazard", "trajectory_segment_hazard", "trajectory_hazard_setting", "context_dim")
#: the named priors of the trajectory posterior (besides what ``hazard`` takes)
TRAJECTORY_HAZARDS = ("constant", "same", "effective")
#: the ``hazard`` settings that read the env (its ``segment_spec``, or its segment process)
ENV_HAZARDS = ("env", "empirical")


class SeCBADPPO(PPO):
    """PPO with SeCBAD's segment-aware belief (paper §3).

    PPO defaults follow the paper: learning rate 7e-4, clip 0.1, entropy 0.01, value 0.5, max grad
    norm 0.5, gamma 0.97, GAE 0.9, 2 epochs.

    The parameters below, by concern (PPO's own, ``learning_rate`` to ``max_grad_norm`` and the
    rest of ``kwargs``, are SB3's and not repeated):

    - **segmentation** (what segments the belief): ``segment_source``, ``hazard``,
      ``trajectory_hazard``, ``max_segment_length``, ``top_k``, ``n_samples``,
      ``likelihood_temperature``, ``noise_scale``, ``hold_margin``, ``placement_margin``, ``context_prior``,
      ``context_noise_floor``;
    - **belief seen by the policy**: ``rollout_belief``, ``predict_belief``, ``normalize_states``;
    - **belief model** (the VAE): ``latent_dim``, ``decode_state``, ``decode_reward``,
      ``decode_context``, ``decoder_noise``, ``vae_kwargs``;
    - **belief-model training**: ``vae_learning_rate``, ``vae_buffer_size``, ``vae_batch_size``,
      ``vae_updates``, ``n_elbo``, ``n_decode``, ``kl_weight``, ``decode_future``, ``decode_current``;
    - **change head** (not the paper's): ``change_head``, ``change_weight``, ``change_updates``,
      ``change_evidence``, ``change_likelihood_weight``, ``change_surprise``;
    - **training aids** (not the paper's, off by default): ``exploration_bonus``,
      ``exploration_fraction``, ``context_guidance``, ``context_guidance_fraction``.

    :param policy: ``"SeCBADPolicy"`` or a subclass
    :param env: env with ``envs.PreviousRewardObservation`` observations and the SeCBAD info contract
    :param segment_source: ``"context"``, ``"oracle"`` or ``"trajectory"``
    :param rollout_belief: belief mode in rollouts: ``"sample"`` (G_t drawn from the posterior, our
        default), ``"mixture"`` (Eq. 8, what the paper's Algorithm 1 collects data with) or ``"map"``
        (G*, the belief the paper's text describes)
    :param predict_belief: belief mode in ``predict`` (``"map"``, ``"mixture"``)
    :param hazard: segment-length prior: ``"env"`` (the exact hazard of the env's ``segment_spec``;
        constant 1/80 when the env describes none), ``"empirical"`` (the paper's "prior 2": the
        hazard of 100,000 segment lengths drawn from the env's own segment process, Monte Carlo),
        a float (constant hazard, the paper's "prior 1" is 1/80), a spec dict or a Hazard
    :param trajectory_hazard: the segment-length prior of the trajectory posterior p(G_t | tau_1:t)
        (``predict``, and the ``"trajectory"`` training source): ``"constant"`` (memoryless, with the
        mean length of ``hazard``: our default, see ``docs/results/detection``), ``"same"``
        (``hazard`` itself, the paper), ``"effective"`` (the Monte-Carlo hazard of *effective*
        segments, merged where a new segment redraws the last one's context within the env's
        ``change_spec``), or any value ``hazard`` takes. The context and oracle sources keep
        ``hazard``: the context reveals every change, transitions do not
    :param max_segment_length: cap on candidate lengths
    :param top_k: keep the ``top_k`` most probable candidates (``None``: all up to the cap)
    :param n_samples: latent draws per candidate when scoring a transition
    :param likelihood_temperature: power of Eq. 6's predictive in the trajectory posterior (in
        ``predict`` and with the ``"trajectory"`` source), in (0, 1]; 1: Eq. 6 as written
    :param noise_scale: factor on the decoders' std in the trajectory posterior's scores (Eq. 6
        or the codebook's; in ``predict`` and with the ``"trajectory"`` source), not the paper's: 1
        scores with the noise as trained. A test-time setting, replaceable at load;
        :meth:`fit_codebook` can pick it by the evidence of the model's own episodes
    :param hold_margin: the MAP reading of the posterior (G*_t and the ``"map"`` belief, what
        ``predict`` acts on) holds the current segment's start until another length is more
        probable by more than this many nats (not the paper's; ``evaluate.py --hold-margin`` reads
        the same rule offline); 0: the plain MAP. A test-time setting, replaceable at load
    :param placement_margin: where that MAP reading switches to a new start, it takes the longest
        length within this many nats of the most probable, the earliest of nearly tied starts (not
        the paper's); 0: the most probable. A test-time setting, replaceable at load
    :param latent_dim: size of the latent context
    :param decode_state: use the transition decoder
    :param decode_reward: use the reward decoder
    :param decode_context: use the context decoder
    :param decoder_noise: the decoders' noise, in the ELBO and in the candidates' predictive (Eq. 6):
        ``"unit"`` (identity covariance, the paper), ``"learned"`` (a learned std per dimension),
        ``"heteroscedastic"`` (a std head beside each decoder's mean) or ``"student_t"`` (a Student-t
        with a learned scale and degrees of freedom per dimension: heavy tails) or
        ``"heteroscedastic_student_t"`` (a Student-t with a scale head and learned degrees of freedom)
    :param change_head: give the VAE a change head (not in the paper; DynaMITE-RL's
        session-termination prediction): it learns from the true segment starts in
        ``info["segment_start"]`` which transitions start a segment, and the trajectory posterior
        splits each candidate's mass by it (:class:`~sb3_secbad.belief.OnlineBeliefEstimator`)
    :param change_weight: weight of the change head's cross-entropy beside the ELBO in the
        ``vae_updates`` joint steps (its gradient reaches the encoder); 0: the head learns in the
        ``change_updates`` steps alone
    :param change_updates: further Adam steps per PPO update that train the change head alone
        (the encoder runs without gradient, a few times cheaper than a VAE step), after the
        ``vae_updates`` joint steps
    :param change_evidence: the trajectory posterior uses the change head (if the VAE has one);
        False: Eq. 6 alone, for comparing the two on one model
    :param change_likelihood_weight: ``beta >= 0``: the trajectory posterior adds ``beta`` times
        Eq. 6's log likelihood ratio of a new segment to the change head's log-odds (a product of the
        two; :class:`~sb3_secbad.belief.OnlineBeliefEstimator`); 0: the head alone. A test-time
        setting (training data are collected with it too), replaceable at load
    :param codebook: ``(K, latent_dim)`` latents (not the paper's): the trajectory posterior scores
        each candidate by the exact predictive of its segment under the decoder with a uniform prior
        on these latents instead of Eq. 6's draws from the encoder's belief
        (:class:`~sb3_secbad.belief.OnlineBeliefEstimator`); ``None``: Eq. 6. Built from a trained
        model's own episodes by :meth:`fit_codebook`, saved with the model
    :param change_surprise: the change head also reads how much better each candidate's belief
        explains the transition than the prior does (``asinh`` of the decoders' log-likelihood
        ratio at the belief's mean, :meth:`~sb3_secbad.belief.BeliefVAE.transition_surprise`), the
        reward's own surprise that a head of the encoder state alone has to learn to compute
    :param vae_kwargs: further ``BeliefVAE`` arguments (embedding, GRU and decoder sizes)
    :param vae_learning_rate: Adam learning rate of the VAE
    :param vae_buffer_size: episodes kept for the VAE
    :param vae_batch_size: episodes per VAE batch
    :param vae_updates: VAE steps per PPO update
    :param n_elbo: prefixes per episode in the ELBO
    :param n_decode: decoded steps per prefix
    :param kl_weight: weight of the KL term
    :param decode_future: the ELBO decodes the prefix's whole segment (True, as VariBAD decodes the
        whole episode) or only its steps up to the prefix (Eq. 3 as written)
    :param decode_current: the ELBO decodes only each prefix's own step (overrides
        ``decode_future``; not the paper's): with ``kl_weight=1`` each prefix's term is a Bayesian
        filter's update, ``q_t ~ q_{t-1} p(e_t | c)`` inside a segment, so the belief is asked to be as
        wide as what its segment has shown, where decoding the whole segment at ``kl_weight`` 0.1 asks
        it to predict steps it has not seen (the ``"one_step"`` source, FANS' stand-in, always does this)
    :param context_prior: ``(mean, std, noise_std)`` of the context source's conjugate model; default
        from the env's ``context_prior``
    :param context_noise_floor: smallest noise std of that model (contexts without noise)
    :param normalize_states: the actor-critic sees running-normalised states, the VAE the raw ones
        (use this instead of ``VecNormalize(norm_obs=True)``)
    :param exploration_bonus: initial weight ``w`` of the reward-error exploration bonus
        ``w (r - r_hat)^2`` added to the reward PPO learns from (``r_hat``: the reward decoder's
        prediction under the belief the policy acted on; see
        :class:`~sb3_secbad.ppo.exploration.ExplorationBonusVecEnv`); 0 disables it
    :param exploration_fraction: fraction of the training run over which ``w`` falls linearly to 0
    :param context_guidance: initial probability that a training episode is guided: its policy
        observations carry the true context (``info["context"]``, normalised with the env's
        ``context_prior``) in an extra ``context_hint`` input; guided episodes are kept from the
        VAE. ``predict`` always gives zeros there. 0 disables it (no extra input)
    :param context_guidance_fraction: fraction of the run over which that probability falls
        linearly to 0 (the rest of the run trains the policy on its belief alone)
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {"SeCBADPolicy": SeCBADPolicy}
    #: the segmentation used by the ELBO and the rollouts is fixed by the class in VariBAD mode
    forced_segment_source: ClassVar[Optional[str]] = None
    #: the VAE has DynaMITE-RL's session prior, the KL target at a session start (``segment_elbo``)
    uses_session_prior: ClassVar[bool] = False
    #: weight of DynaMITE-RL's consistency term in the ELBO (``segment_elbo``); 0: none
    consistency_weight: float = 0.0
    #: the rollouts leave the policy's input normalisers as they are (:meth:`fit_change_head`)
    _frozen_normalizers: bool = False

    def __init__(
        self,
        policy: Union[str, Type[SeCBADPolicy]] = "SeCBADPolicy",
        env: Union[GymEnv, str, None] = None,
        learning_rate: float = 7e-4,
        n_steps: int = 256,
        batch_size: int = 256,
        n_epochs: int = 2,
        gamma: float = 0.97,
        gae_lambda: float = 0.9,
        clip_range: float = 0.1,
        ent_coef: float = 0.01,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        segment_source: str = "context",
        rollout_belief: str = "sample",
        predict_belief: str = "map",
        hazard: Any = "env",
        trajectory_hazard: Any = "constant",
        max_segment_length: Optional[int] = 200,
        top_k: Optional[int] = 32,
        n_samples: int = 4,
        likelihood_temperature: float = 1.0,
        noise_scale: float = 1.0,
        hold_margin: float = 0.0,
        placement_margin: float = 0.0,
        latent_dim: int = 5,
        decode_state: bool = False,
        decode_reward: bool = True,
        decode_context: bool = True,
        decoder_noise: str = "unit",
        change_head: bool = False,
        change_weight: float = 1.0,
        change_updates: int = 0,
        change_evidence: bool = True,
        change_likelihood_weight: float = 0.0,
        change_surprise: bool = False,
        codebook: Optional[np.ndarray] = None,
        vae_kwargs: Optional[Dict[str, Any]] = None,
        vae_learning_rate: float = 1e-3,
        vae_buffer_size: int = 10_000,
        vae_batch_size: int = 10,
        vae_updates: int = 1,
        n_elbo: int = 50,
        n_decode: int = 50,
        kl_weight: float = 0.1,
        decode_future: bool = True,
        decode_current: bool = False,
        context_prior: Optional[Tuple] = None,
        context_noise_floor: float = 0.05,
        normalize_states: bool = False,
        exploration_bonus: float = 0.0,
        exploration_fraction: float = 0.5,
        context_guidance: float = 0.0,
        context_guidance_fraction: float = 0.5,
        _init_setup_model: bool = True,
        **kwargs,
    ):
        if self.forced_segment_source is None:
            get_segment_source(segment_source, allowed=TRAINING_SOURCES)
        for name, value, allowed in (
            ("rollout_belief", rollout_belief, BELIEF_MODES),
            ("predict_belief", predict_belief, BELIEF_MODES),
        ):
            if value not in allowed:
                raise ValueError(f"{name}: expected one of {list(allowed)}, got {value!r}")
        self.segment_source = self.forced_segment_source or segment_source
        self.rollout_belief, self.predict_belief = rollout_belief, predict_belief
        self.hazard = hazard
        self.trajectory_hazard = trajectory_hazard
        #: the hazards and the size of ``info["context"]`` as resolved from the env at set-up
        self.resolved: Optional[ResolvedSettings] = None
        # checked here, so that a bad value stops the set-up rather than the first rollout
        self.max_segment_length = check_positive_int("max_segment_length", max_segment_length, allow_none=True)
        self.top_k = check_positive_int("top_k", top_k, allow_none=True)
        self.n_samples = check_positive_int("n_samples", n_samples)
        self.likelihood_temperature = check_probability("likelihood_temperature", likelihood_temperature)
        self.noise_scale = check_positive("noise_scale", noise_scale)
        self.hold_margin = check_non_negative("hold_margin", hold_margin)
        self.placement_margin = check_non_negative("placement_margin", placement_margin)
        #: the evidence of each noise scale that :meth:`fit_codebook` compared (``None``: not fitted)
        self.noise_scale_evidence: Optional[Dict[float, float]] = None
        self.latent_dim = check_positive_int("latent_dim", latent_dim)
        self.decode_state, self.decode_reward, self.decode_context = decode_state, decode_reward, decode_context
        if decoder_noise not in DECODER_NOISE:
            raise ValueError(f"decoder_noise: expected one of {list(DECODER_NOISE)}, got {decoder_noise!r}")
        self.decoder_noise = decoder_noise
        if change_head and not self.source.allows_change_head:
            raise ValueError("change_head: a one-segment-per-episode belief (VariBAD) has no segment to end; use False")
        self.change_head = bool(change_head)
        self.change_weight = check_non_negative("change_weight", change_weight)
        change_updates = check_count("change_updates", change_updates)
        if change_updates > 0 and not change_head:
            raise ValueError(
                f"change_updates: training a change head needs change_head=True, got change_updates={change_updates}"
            )
        self.change_updates = change_updates
        self.change_evidence = bool(change_evidence)
        self.change_likelihood_weight = check_non_negative("change_likelihood_weight", change_likelihood_weight)
        if change_surprise and not change_head:
            raise ValueError("change_surprise: the surprise is an input of the change head; it needs change_head=True")
        self.change_surprise = bool(change_surprise)
        self.codebook = None if codebook is None else check_codebook(codebook, self.latent_dim).numpy()
        self.vae_kwargs = dict(vae_kwargs or {})
        self.vae_learning_rate = check_non_negative("vae_learning_rate", vae_learning_rate)
        self.vae_buffer_size = check_positive_int("vae_buffer_size", vae_buffer_size)
        self.vae_batch_size = check_positive_int("vae_batch_size", vae_batch_size)
        self.vae_updates = check_count("vae_updates", vae_updates)
        self.n_elbo, self.n_decode = check_positive_int("n_elbo", n_elbo), check_positive_int("n_decode", n_decode)
        self.kl_weight = check_non_negative("kl_weight", kl_weight)
        self.decode_future = decode_future
        self.decode_current = bool(decode_current)
        self.context_prior, self.context_noise_floor = context_prior, context_noise_floor
        self.normalize_states = normalize_states
        self.exploration_bonus = check_non_negative("exploration_bonus", exploration_bonus)
        self.exploration_fraction = check_probability("exploration_fraction", exploration_fraction)
        if self.exploration_bonus > 0 and not decode_reward:
            raise ValueError(
                "exploration_bonus: the reward-error bonus needs the reward decoder; "
                "set decode_reward=True or exploration_bonus=0"
            )
        self.context_guidance = check_probability("context_guidance", context_guidance, low_open=False)
        self.context_guidance_fraction = check_probability("context_guidance_fraction", context_guidance_fraction)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            _init_setup_model=False,
            **kwargs,
        )
        if _init_setup_model:
            self._setup_model()

    @property
    def source(self) -> SegmentSource:
        """The segment source (:mod:`sb3_secbad.belief.segment_sources`) of the rollouts and the
        ELBO: the class's own where it forces one (so a FANS model saved when it shared the name
        ``"episode"`` with VariBAD loads as FANS), else ``segment_source``'s."""
        return get_segment_source(self.forced_segment_source or self.segment_source)

    # ------------------------------------------------------------------ set-up
    def _env_attribute(self, name: str):
        if self.env is None:
            return None
        try:
            return self.env.get_attr(name, indices=[0])[0]
        except AttributeError:
            return None

    def _resolve_hazard(self, hazard: Any, name: str = "hazard") -> Any:
        """A hazard the estimators can use: ``hazard`` itself, or for ``"env"`` the env's
        ``segment_spec`` (the paper's "prior 1", a constant 1/80, when the env describes none), for
        ``"empirical"`` the Monte-Carlo hazard of the env's segment process.

        :param hazard: the setting
        :param name: the setting's name, for errors
        """
        if not isinstance(hazard, str):
            return hazard
        if hazard not in ENV_HAZARDS:
            raise ValueError(f"{name}: expected 'env', 'empirical', a float, a spec dict or a Hazard, got {hazard!r}")
        if hazard == "empirical":
            process = self._env_attribute("process")
            if not hasattr(process, "sample_duration"):
                raise ValueError(
                    f"{name}: 'empirical' draws segment lengths from the env's segment process "
                    "(env.process.sample_duration), and this env has none"
                )
            return hazard_from_sampler(lambda rng, size: [process.sample_duration(rng) for _ in range(size)])
        spec = self._env_attribute("segment_spec")
        if spec is None:
            warnings.warn(
                f"{name}='env': the env has no segment_spec (sb3_secbad.check_context_env lists what SeCBAD reads); "
                "the prior is the paper's constant hazard 1/80",
                stacklevel=2,
            )
            return ConstantHazard(1 / 80)
        return dict(spec)

    def _resolve_trajectory_hazard(self, segment_hazard: Any) -> Any:
        """The trajectory posterior's hazard (see ``trajectory_hazard``), from the resolved
        ``segment_hazard`` and, for ``"effective"``, the env's segment process and ``change_spec``."""
        if isinstance(self.trajectory_hazard, str) and self.trajectory_hazard in TRAJECTORY_HAZARDS:
            if self.trajectory_hazard == "same":
                return segment_hazard
            if self.trajectory_hazard == "constant":
                return memoryless_hazard(segment_hazard)
            process, change_spec = self._env_attribute("process"), self._env_attribute("change_spec")
            if not hasattr(process, "sample_duration") or not hasattr(process, "sample_context") or change_spec is None:
                raise ValueError(
                    "trajectory_hazard: 'effective' simulates the env's segment process (env.process."
                    "sample_duration and sample_context) and its change_spec, and this env lacks them"
                )
            return effective_hazard(
                process.sample_duration, process.sample_context, change_spec["threshold"], change_spec.get("period")
            )
        if isinstance(self.trajectory_hazard, str) and self.trajectory_hazard not in ENV_HAZARDS:
            raise ValueError(
                f"trajectory_hazard: expected one of {list(TRAJECTORY_HAZARDS)}, 'env', 'empirical', a float, a spec dict "
                f"or a Hazard, got {self.trajectory_hazard!r}"
            )
        return self._resolve_hazard(self.trajectory_hazard, "trajectory_hazard")

    def _resolve_context_dim(self) -> int:
        """Size of ``info["context"]``, read from the reset info of the first env (the env is reset
        if it has not been yet); 0 when the env gives no context."""
        if self.env is None:
            return 0
        if not getattr(self.env.unwrapped, "reset_infos", [{}])[0]:
            self.env.reset()  # fills reset_infos
        contexts = [info.get("context") for info in getattr(self.env.unwrapped, "reset_infos", [])]
        if not contexts or contexts[0] is None:
            if self.source.needs_context:
                raise ValueError(
                    f"segment_source={self.source.name!r} needs info['context'] from the env (the SeCBAD info contract)"
                )
            return 0
        return int(np.asarray(contexts[0]).size)

    def _resolve_settings(self, stored: Optional[ResolvedSettings]) -> ResolvedSettings:
        """The settings derived from the options and the env (:class:`ResolvedSettings`): what was
        read from the env is kept from ``stored`` (a loaded model's, which needs no env); the
        trajectory posterior's hazard is derived again where no env is needed or its setting
        changed (so that ``load(trajectory_hazard=...)`` takes effect).

        :param stored: the settings saved with the model, None at the first set-up
        """
        segment_hazard = self._resolve_hazard(self.hazard) if stored is None else stored.segment_hazard
        from_env = isinstance(self.trajectory_hazard, str) and self.trajectory_hazard in ("effective", *ENV_HAZARDS)
        if stored is None or stored.trajectory_hazard != self.trajectory_hazard or not from_env:
            trajectory_segment_hazard = self._resolve_trajectory_hazard(segment_hazard)
        else:
            trajectory_segment_hazard = stored.trajectory_segment_hazard
        context_dim = self._resolve_context_dim() if stored is None else stored.context_dim
        return ResolvedSettings(segment_hazard, trajectory_segment_hazard, self.trajectory_hazard, context_dim)

    def belief_policy_kwargs(self) -> Dict[str, Any]:
        """The policy's belief settings, derived from this algorithm's options (which alone are
        stored) and what set-up resolved from them and the env (``resolved``)."""
        return {
            "vae_kwargs": dict(
                latent_dim=self.latent_dim,
                decode_state=self.decode_state,
                decode_reward=self.decode_reward,
                decode_context=self.decode_context,
                decoder_noise=self.decoder_noise,
                change_head=self.change_head,
                **({"session_prior": True} if self.uses_session_prior else {}),
                **({"change_surprise": True} if self.change_surprise else {}),
                **self.vae_kwargs,
            ),
            "context_dim": self.resolved.context_dim,
            "estimator_kwargs": dict(
                hazard=self.resolved.segment_hazard,
                trajectory_hazard=self.resolved.trajectory_segment_hazard,
                max_segment_length=self.max_segment_length,
                top_k=self.top_k,
                n_samples=self.n_samples,
                # checked here too: SB3's load(**kwargs) replaces attributes without __init__
                likelihood_temperature=check_probability("likelihood_temperature", self.likelihood_temperature),
                noise_scale=check_positive("noise_scale", self.noise_scale),
                hold_margin=check_non_negative("hold_margin", self.hold_margin),
                placement_margin=check_non_negative("placement_margin", self.placement_margin),
                change_evidence=self.change_evidence,
                change_likelihood_weight=check_non_negative("change_likelihood_weight", self.change_likelihood_weight),
                **({} if self.codebook is None else {"codebook": check_codebook(self.codebook, self.latent_dim)}),
            ),
            "predict_belief": self.predict_belief,
            "predict_source": self.source.predict_source,
            "normalize_states": self.normalize_states,
        }

    def belief_observation_space(self, env_space: spaces.Dict) -> spaces.Dict:
        """The policy's observation space: the env's plus ``"belief"`` (normalised mean and
        log-variance) and, with context guidance, ``"context_hint"``."""
        belief_space = spaces.Box(-np.inf, np.inf, (2 * self.latent_dim,), np.float32)
        space = {**env_space.spaces, BELIEF_KEY: belief_space}
        if self.context_guidance > 0:
            if self.resolved.context_dim < 1:
                raise ValueError(
                    "context_guidance: guiding episodes needs info['context'] from the env (the SeCBAD info contract)"
                )
            space[CONTEXT_HINT_KEY] = spaces.Box(-np.inf, np.inf, (self.resolved.context_dim + 1,), np.float32)
        return spaces.Dict(space)

    def _check_saved_format(self) -> None:
        """Read a model saved before the derived settings were grouped in ``resolved`` (the four
        attributes one by one: grouped here), and stop with one line on a format this version no
        longer reads (the belief settings in ``policy_kwargs``, or a part of the four missing;
        both predate any committed artefact: retraining is the way on)."""
        old_keys = [key for key in _UNSTORED_POLICY_KEYS if key in self.policy_kwargs]
        if old_keys:
            raise ValueError(
                f"policy_kwargs: the belief settings are the algorithm's own options, got {old_keys} (a model saved by"
                " a version of sb3-secbad before they were stored once cannot be loaded: retrain it)"
            )
        ungrouped = [key for key in _UNGROUPED_SETTING_KEYS if key in self.__dict__]
        if len(ungrouped) == len(_UNGROUPED_SETTING_KEYS):
            # the attributes' order is the dataclass's fields' (``trajectory_hazard`` was stored as
            # ``trajectory_hazard_setting``)
            self.resolved = ResolvedSettings(*(self.__dict__.pop(key) for key in _UNGROUPED_SETTING_KEYS))
        elif ungrouped:
            raise ValueError(
                f"this model stores {ungrouped} one by one: it was saved by a version of sb3-secbad before they were"
                " grouped in `resolved` (sb3_secbad.ppo.settings.ResolvedSettings) and cannot be loaded: retrain it"
            )

    def _setup_model(self) -> None:
        """SB3's on-policy set-up (``OnPolicyAlgorithm`` and ``PPO._setup_model``, whose steps are
        repeated here) with the rollout buffer and the policy on the belief-augmented space, while
        ``observation_space`` stays the env's (``set_env`` and ``load`` check envs against it); then
        the VAE's optimizer and buffer."""
        check_observation_space(self.observation_space)
        if isinstance(self.env, VecNormalize) and self.env.norm_obs:
            raise ValueError(
                "env: VecNormalize(norm_obs=True) would hide the raw states from the belief model; use "
                "norm_obs=False (reward normalisation is fine) and normalize_states=True"
            )
        self._check_saved_format()
        self.resolved = self._resolve_settings(self.resolved)
        self.policy_observation_space = self.belief_observation_space(self.observation_space)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = DictRolloutBuffer
        self.rollout_buffer = self.rollout_buffer_class(
            self.n_steps,
            self.policy_observation_space,
            self.action_space,
            device=self.device,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            n_envs=self.n_envs,
            **self.rollout_buffer_kwargs,
        )
        self.policy = self.policy_class(
            self.policy_observation_space,
            self.action_space,
            self.lr_schedule,
            use_sde=self.use_sde,
            **{**self.policy_kwargs, **self.belief_policy_kwargs()},
        ).to(self.device)
        self.clip_range = FloatSchedule(self.clip_range)
        if self.clip_range_vf is not None:
            if isinstance(self.clip_range_vf, (float, int)) and self.clip_range_vf <= 0:
                raise ValueError(f"clip_range_vf: expected a positive number or None, got {self.clip_range_vf}")
            self.clip_range_vf = FloatSchedule(self.clip_range_vf)
        self.exploration_schedule = LinearSchedule(self.exploration_bonus, 0.0, self.exploration_fraction)
        self.guidance_schedule = LinearSchedule(self.context_guidance, 0.0, self.context_guidance_fraction)
        self.vae_optimizer = torch.optim.Adam(self.policy.vae.parameters(), lr=self.vae_learning_rate)
        self.vae_buffer = EpisodeBuffer(self.vae_buffer_size)
        self._vae_rng = np.random.default_rng(self.seed)
        self._vae_generator = torch.Generator(device=self.device).manual_seed(0 if self.seed is None else self.seed)

    def _rollout_context_prior(self):
        if not self.source.needs_context:
            return None
        prior = self.context_prior
        if prior is None:
            described = self._env_attribute("context_prior")
            if described is None:
                raise ValueError("context_prior: the env has no `context_prior`; pass (mean, std, noise_std)")
            prior = (described["mean"], described["std"], described["noise_std"])
        mean, std, noise = prior
        return (mean, std, np.maximum(np.asarray(noise, dtype=np.float64), self.context_noise_floor))

    def _context_scale(self):
        """``(mean, std)`` of the context for the guidance hint."""
        described = self._env_attribute("context_prior")
        if described is None:
            raise ValueError(
                "context_guidance: the env has no `context_prior` (mean and std of the context) to normalise the hint"
            )
        return described["mean"], np.maximum(np.asarray(described["std"], dtype=np.float64), 1e-6)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback=None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ):
        if not isinstance(self.env, ROLLOUT_LAYERS):
            env = self.env
            if self.context_guidance > 0:
                env = ContextGuidanceVecEnv(
                    env,
                    self._context_scale(),
                    self.guidance_schedule,
                    seed=self.seed,
                    progress_remaining=self._current_progress_remaining,  # the guidance of the first reset's episodes
                )
            self.env = BeliefVecEnv(
                env,
                self.policy,
                self.source,
                self.rollout_belief,
                self.vae_buffer,
                context_prior=self._rollout_context_prior(),
                seed=self.seed,
                on_belief=self._update_input_normalizers,
            )
            if self.exploration_bonus > 0:
                self.env = ExplorationBonusVecEnv(self.env, self.exploration_schedule)
            self._last_obs = None  # the wrapped env's first observation carries the belief
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _update_input_normalizers(self, mean: torch.Tensor, logvar: torch.Tensor, states: torch.Tensor) -> None:
        """Update the policy's running normalisers of its belief and state inputs with a rollout
        step (the belief layer calls it before building the observations of that step), unless
        they are frozen (:meth:`fit_change_head`)."""
        if self._frozen_normalizers:
            return
        self.policy.belief_normalizer.update(torch.cat([mean, logvar], dim=-1))
        if self.policy.state_normalizer is not None:
            self.policy.state_normalizer.update(states)

    def _rollout_layers(self) -> List[RolloutLayer]:
        """The rollout's layers over the training env, outermost first (empty before ``learn``)."""
        layers, env = [], self.env
        while isinstance(env, ROLLOUT_LAYERS):
            layers.append(env)
            env = env.venv
        return layers

    def get_env(self):
        """The training env as it was given, without the rollout's :class:`BeliefVecEnv` layer, so
        that callbacks mirroring it see the wrappers their own env has (``EvalCallback`` syncs
        ``VecNormalize`` statistics layer by layer)."""
        env = super().get_env()
        while isinstance(env, ROLLOUT_LAYERS):
            env = env.venv
        return env

    def set_env(self, env, force_reset: bool = True) -> None:
        while isinstance(env, ROLLOUT_LAYERS):
            env = env.venv
        super().set_env(env, force_reset=force_reset)

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's ``save``, written atomically: to a temporary file beside the target, then renamed,
        so an interrupted save never leaves a truncated model (checkpoints included).

        :param path: file path (``.zip`` is added when it has no suffix) or an open file
        :param exclude: attributes not to save
        :param include: attributes to save in any case
        """
        if not isinstance(path, (str, pathlib.Path)):
            return super().save(path, exclude, include)
        target = pathlib.Path(path)
        if target.suffix == "":
            target = target.with_name(target.name + ".zip")
        target.parent.mkdir(parents=True, exist_ok=True)
        temporary = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        try:
            super().save(temporary, exclude, include)
            os.replace(temporary, target)
        finally:
            temporary.unlink(missing_ok=True)

    def _excluded_save_params(self) -> List[str]:
        return super()._excluded_save_params() + ["vae_buffer", "_vae_rng", "_vae_generator", "policy_observation_space"]

    def _get_torch_save_params(self) -> Tuple[List[str], List[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return state_dicts + ["vae_optimizer"], variables

    # ------------------------------------------------------------------ training
    def train_vae(self) -> Optional[Dict[str, float]]:
        """``vae_updates`` Adam steps on the segment ELBO; returns the mean loss terms."""
        if len(self.vae_buffer) == 0:
            return None
        self.policy.vae.train()
        totals: Dict[str, float] = {}
        for _ in range(self.vae_updates):
            batch, segment_start, stored = self.vae_buffer.sample(self.vae_batch_size, self._vae_rng, self.device)
            segmentation = self.source.training_segmentation(batch, segment_start, stored)
            terms = segment_elbo(
                self.policy.vae,
                batch,
                segmentation,
                n_elbo=self.n_elbo,
                n_decode=self.n_decode,
                kl_weight=self.kl_weight,
                decode_future=self.decode_future,
                generator=self._vae_generator,
                decode_current=self.decode_current or self.source.decode_current_step,
                reset_encoder=self.source.reset_encoder,
                session_prior=self.uses_session_prior,
                consistency_weight=self.consistency_weight,
            )
            loss = terms["loss"]
            if self.policy.vae.change_decoder is not None and self.change_weight > 0:
                change = change_loss(self.policy.vae, batch, segment_start, reset_encoder=self.source.reset_encoder)
                loss = loss + self.change_weight * change["loss"]
                terms.update({f"change_{key}": value for key, value in change.items()})
            self.vae_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.vae_optimizer.step()
            for key, value in terms.items():
                totals[key] = totals.get(key, 0.0) + float(value.detach()) / self.vae_updates
        head_loss = self.train_change_head(self.change_updates)
        if head_loss is not None:
            totals["change_head_loss"] = head_loss
        self.vae_optimizer.zero_grad(set_to_none=True)
        return totals

    def train_change_head(self, n_updates: int) -> Optional[float]:
        """``n_updates`` Adam steps of the change head alone (the encoder runs without gradient);
        returns their mean cross-entropy (``None`` without a head, updates or stored episodes)."""
        if self.policy.vae.change_decoder is None or n_updates == 0 or len(self.vae_buffer) == 0:
            return None
        self.policy.vae.train()
        total = 0.0
        for _ in range(n_updates):
            # only the head's parameters get a gradient, so Adam moves only them
            batch, segment_start, _ = self.vae_buffer.sample(self.vae_batch_size, self._vae_rng, self.device)
            loss = change_loss(
                self.policy.vae, batch, segment_start, train_encoder=False, reset_encoder=self.source.reset_encoder
            )["loss"]
            self.vae_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.vae_optimizer.step()
            total += float(loss.detach())
        self.vae_optimizer.zero_grad(set_to_none=True)
        return total / n_updates

    def fit_change_head(self, total_timesteps: int, n_updates: int, progress_bar: bool = False) -> Dict[str, float]:
        """Give a trained model a change head (if it has none) and train the head alone on the
        model's own rollouts, without touching the policy or the rest of the VAE: collect
        ``total_timesteps`` steps with the training env (as :meth:`learn` collects them, PPO's update
        skipped), then ``n_updates`` head-only steps (:meth:`train_change_head`) on the episodes collected.
        The trajectory posterior uses the head from then on (``change_evidence``).

        :param total_timesteps: env steps to collect (rounded up to whole rollouts)
        :param n_updates: Adam steps of the head
        :param progress_bar: show SB3's progress bar while collecting
        :return: the mean loss terms of the head's steps (``change_head_loss``)
        """
        if self.env is None:
            raise ValueError("env: fit_change_head collects rollouts; load the model with an env or call set_env first")
        if not self.source.allows_change_head:
            raise ValueError("change_head: a one-segment-per-episode belief (VariBAD) has no segment to end")
        n_updates = check_positive_int("n_updates", n_updates)
        if self.policy.vae.change_decoder is None:
            self.policy.vae.change_surprise = self.change_surprise
            self.policy.vae.add_change_head()
            # one parameter group over the whole VAE, as _setup_model builds it (so that the saved
            # optimizer state loads); Adam's moments restart
            self.vae_optimizer = torch.optim.Adam(self.policy.vae.parameters(), lr=self.vae_learning_rate)
        self.change_head = True
        # the policy's input normalisers stay as they were while it collects, so it acts as before
        self._frozen_normalizers = True
        try:
            _, callback = self._setup_learn(total_timesteps, None, reset_num_timesteps=False, progress_bar=progress_bar)
            callback.on_training_start(locals(), globals())
            start = self.num_timesteps
            while self.num_timesteps < start + total_timesteps:
                if not self.collect_rollouts(self.env, callback, self.rollout_buffer, self.n_steps):
                    break
            callback.on_training_end()
        finally:
            del self._frozen_normalizers  # back to the class's False (not an attribute saved with the model)
        head_loss = self.train_change_head(n_updates)
        terms = {} if head_loss is None else {"change_head_loss": head_loss}
        self.num_timesteps = start  # nothing was learned by the policy
        for key, value in terms.items():
            self.logger.record(f"vae/{key}", value)
        return terms

    def fit_codebook(
        self,
        env: VecEnv,
        size: int = 1024,
        seed: Optional[int] = None,
        n_episodes: Optional[int] = None,
        min_length: int = 20,
        noise_scales: Optional[Sequence[float]] = None,
    ) -> np.ndarray:
        """Build the codebook from this model's own settled beliefs
        (:func:`~sb3_secbad.ppo.codebook.collect_codebook`: ``size`` latents, episodes of the
        ``"codebook"`` set by default, never the validation or test ones) and use it from now on
        (:attr:`codebook`, saved with the model).

        :param env: a one-env VecEnv as the model was trained on (``evaluate.py``'s)
        :param noise_scales: also set :attr:`noise_scale` to the one of these with the highest
            evidence of the same episodes under the codebook
            (:func:`~sb3_secbad.ppo.codebook.fit_noise_scale`; the evidence per scale is kept in
            :attr:`noise_scale_evidence`); ``None``: leave it
        :return: the ``(K, latent_dim)`` codebook
        """
        self.codebook, inputs = collect_codebook_and_episodes(self, env, size, seed, n_episodes, min_length)
        self.policy.estimator_kwargs["codebook"] = check_codebook(self.codebook, self.latent_dim)
        if noise_scales is not None:
            self.noise_scale, evidence = fit_noise_scale(self, inputs, noise_scales)
            self.noise_scale_evidence = {float(scale): float(value) for scale, value in zip(noise_scales, evidence)}
            self.policy.estimator_kwargs["noise_scale"] = self.noise_scale
        return self.codebook

    def train(self) -> None:
        vae_terms = self.train_vae()
        if vae_terms is not None:
            for key, value in vae_terms.items():
                self.logger.record(f"vae/{key}", value)
        super().train()

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's, with :class:`~sb3_secbad.ppo.callbacks.RolloutBeliefCallback` before the given
        callbacks (it drives the rollout layers: their logger and per-rollout schedules, which the
        given callbacks then see as set, and logs the rollout posterior's detection statistics and
        the bonus weight)."""
        if callback is None:
            callbacks = []
        elif isinstance(callback, list):
            callbacks = list(callback)
        else:
            callbacks = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
        return super()._init_callback([RolloutBeliefCallback()] + callbacks, progress_bar)


class VariBADPPO(SeCBADPPO):
    """VariBAD (Zintgraf et al. 2020) on the same machinery: SeCBADPPO with one segment per episode
    (the rollout belief encodes the whole episode; the ELBO decodes the whole episode from every
    prefix with the KL to the previous posterior). Every line but the segmentation is shared."""

    forced_segment_source = "episode"


class FANSPPO(VariBADPPO):
    """The paper's stand-in for the Markovian-context family (FANS-RL, Feng et al. 2022): a
    *one-step VariBAD*. As in VariBAD the encoder reads the whole trajectory so far at every step,
    but the decoder reconstructs only the current step instead of the whole episode, so the latent
    is pushed to explain what holds now, as a context that may change at every step would be
    (the paper's appendix, on related work). FANS-RL proper also factors the context into change
    factors with a learned transition between steps; that is not modelled here. Every line but the
    decoded window (its segment source, ``one_step``) is VariBADPPO's."""

    forced_segment_source = "one_step"


class DynaMITEPPO(VariBADPPO):
    """DynaMITE-RL (Liang et al., NeurIPS 2024, arXiv 2402.15957) on the same machinery: a VariBAD-style
    belief whose ELBO knows the sessions (segments) that training sees in ``info["segment_start"]``.

    Its three modifications of VariBAD, each a term of :func:`~sb3_secbad.belief.segment_elbo`:

    - **session reconstruction masking**: a prefix decodes only the transitions of its own session
      (VariBAD: the whole episode);
    - **prior latent conditioning**: the KL target of the belief at a session start is a learned
      prior ``p(c_i | c_{i-1})`` of the previous session's final belief
      (:meth:`~sb3_secbad.belief.BeliefVAE.session_prior`, trained through that KL), within a
      session the previous step's belief (VariBAD's);
    - **session consistency**: ``consistency_weight`` times a hinge on the belief moving away from
      its session's final belief (in KL) from one step to the next.

    The encoder is one GRU over the whole episode, never restarted (session ends are not observed
    when acting), and its **session-termination** prediction is the change head
    (``change_head``, forced on) read from the episode's encoder state and the arriving transition,
    trained on ``info["segment_start"]`` with weight ``change_weight`` beside the ELBO (its gradient
    reaches the encoder). When acting (rollouts and ``predict``, segment source ``"session"``) the
    policy sees the belief of that GRU, which the masked ELBO and the conditioned prior train to
    forget a finished session by itself; the predicted session end (probability above 1/2) does
    not gate it, and marks G*_t (steps since the last predicted end), which the detection metrics
    score as they score SeCBAD's G*_t.

    Where this departs from the paper: no grid-world-specific parts; the network sizes are this
    project's VariBAD ones (the paper's differ per domain); the paper leaves unsaid whether the
    session's final belief in the consistency term passes gradient (here it does not) and how the
    predicted termination enters the policy (here it does not: the policy's input is VariBAD's).

    :param consistency_weight: weight of the session-consistency term
    :param change_weight: weight of the session-termination cross-entropy (1: as the ELBO's terms)
    :param kwargs: :class:`SeCBADPPO`'s (``segment_source`` is fixed to ``"session"``)
    """

    forced_segment_source = "session"
    uses_session_prior = True

    def __init__(self, *args, consistency_weight: float = 1.0, change_weight: float = 1.0, **kwargs):
        if not kwargs.pop("change_head", True):
            raise ValueError("change_head: DynaMITE-RL's session ends are predicted by the change head; it cannot be False")
        self.consistency_weight = check_non_negative("consistency_weight", consistency_weight)
        super().__init__(*args, change_head=True, change_weight=change_weight, **kwargs)
