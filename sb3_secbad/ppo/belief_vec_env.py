"""The rollout side of SeCBAD: a VecEnv wrapper that runs the training estimator.

SeCBADPPO wraps its training env in :class:`BeliefVecEnv`, so that SB3's own ``collect_rollouts``
runs unchanged: every observation it sees (and stores in the rollout buffer, and bootstraps from at
time-outs) already holds the normalised belief ``b_t``. On each step the wrapper

1. feeds the transition ``(s_{t-1}, a_{t-1}, r_{t-1}, s_t)`` of every env to the estimator (for a
   finished episode: its terminal observation, whose belief is written back into
   ``info["terminal_observation"]``), with ``info["context"]`` / ``info["segment_start"]`` for the
   ``context`` / ``oracle`` segment sources, hands the new belief to ``on_belief`` (where the
   algorithm updates its policy's input normalisers), then restarts the estimator where an episode
   ended;
2. records the episode (states, executed actions, rewards, contexts, true segment starts, and for
   the ``trajectory`` source a segmentation drawn from the estimator's posteriors) and hands
   complete episodes to the VAE buffer;
3. leaves each finished episode's trace with the recorder, whose detection statistics
   :class:`~sb3_secbad.ppo.callbacks.RolloutBeliefCallback` logs at the end of each rollout (the
   per-step means, posterior entropy, bonus and guided share, go straight to the SB3 logger's
   ``record_mean``);
4. publishes the transition it absorbed (:attr:`BeliefVecEnv.last_transition`), which the
   exploration bonus (:class:`~sb3_secbad.ppo.exploration.ExplorationBonusVecEnv`, a layer of its
   own above this one) scores.

The context guidance is a layer of its own below this one
(:class:`~sb3_secbad.ppo.guidance.ContextGuidanceVecEnv`): its ``context_hint`` observation passes
through to the policy's, and the episodes it marks as guided (``info["guided_episode"]``) are kept
from the VAE.

The reward the VAE sees is ``previous_reward`` from the observation (the env's own reward, also under
``VecNormalize(norm_reward=True)``).
"""

from typing import Callable, Dict, List, NamedTuple, Optional, Union

import numpy as np
import torch
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_secbad.belief import SegmentSource, get_segment_source
from sb3_secbad.inference import sample_segmentation, truth_of
from sb3_secbad.ppo.buffers import EpisodeBuffer, EpisodeRecord
from sb3_secbad.ppo.guidance import GUIDED_EPISODE_KEY, reset_infos
from sb3_secbad.ppo.policies import CONTEXT_HINT_KEY, OBSERVATION_KEY, PREVIOUS_REWARD_KEY, SeCBADPolicy
from sb3_secbad.ppo.recorder import EpisodeRecorder
from sb3_secbad.validation import check_finite_array

#: segmentations drawn per finished episode; the VAE update picks one at random
_SEGMENTATION_DRAWS = 4
#: initial number of recorded posterior columns when the segment length has no cap (doubled as needed)
_UNCAPPED_WIDTH = 64


class StepInfo(NamedTuple):
    """What the wrapper reads from one step's infos (the SeCBAD info contract), one row per env."""

    #: ``(n_envs, context_dim)`` ``info["context"]``, ``None`` where an env reports none
    contexts: Optional[torch.Tensor]
    #: ``(n_envs,)`` ``info["segment_start"]``
    segment_start: np.ndarray
    #: ``(n_envs,)`` ``info["segment_length"]`` (0: unknown)
    true_length: np.ndarray
    #: ``(n_envs, latent_dim)`` ``info["latent_context"]`` (0 where absent)
    latent_context: np.ndarray


class Transition(NamedTuple):
    """One step's transition of every env, as the belief absorbed it (all on the policy's device)."""

    #: ``(n_envs, obs_dim)`` raw s_{t-1}
    previous_obs: torch.Tensor
    #: ``(n_envs, action_dim)`` a_{t-1} as the VAE sees it
    actions: torch.Tensor
    #: ``(n_envs,)`` the env's own r_{t-1}
    rewards: torch.Tensor
    #: ``(n_envs, obs_dim)`` raw s_t (the terminal observation where an episode ended)
    arrived: torch.Tensor
    #: ``(n_envs, latent_dim)`` the belief mean the policy acted on at t - 1
    acted_mean: torch.Tensor


class BeliefVecEnv(VecEnvWrapper):
    """Adds the rollout estimator's belief to every observation and records episodes.

    :param venv: the training env (observations from ``PreviousRewardObservation``; with the
        ``context_hint`` key where the policy's observations have it, from the guidance layer)
    :param policy: the policy (VAE, estimator settings, how its observations are built)
    :param segment_source: what drives the rollout segmentation (a name or a
        :class:`~sb3_secbad.belief.SegmentSource`)
    :param belief_mode: ``"sample"``, ``"map"`` or ``"mixture"``
    :param episode_buffer: where complete episodes go
    :param context_prior: the conjugate context model's ``(mean, std, noise_std)`` (``context`` source)
    :param seed: seed of the estimator's random draws
    :param logger: the SB3 logger the per-step means go to (``record_mean``; ``None``: not logged)
    :param on_belief: called on every step with the new belief ``(mean, logvar)`` and the arrived
        states, before the policy's observations are built from them: the algorithm updates its
        policy's input normalisers there (``None``: nothing is updated)
    """

    def __init__(
        self,
        venv: VecEnv,
        policy: SeCBADPolicy,
        segment_source: Union[str, SegmentSource],
        belief_mode: str,
        episode_buffer: EpisodeBuffer,
        context_prior=None,
        seed: Optional[int] = None,
        logger: Optional[Logger] = None,
        on_belief: Optional[Callable[[torch.Tensor, torch.Tensor, torch.Tensor], None]] = None,
    ):
        self.with_hint = CONTEXT_HINT_KEY in policy.observation_space.spaces
        if self.with_hint != (CONTEXT_HINT_KEY in getattr(venv.observation_space, "spaces", {})):
            raise ValueError(
                f"venv: the policy's observations {'have' if self.with_hint else 'have no'} '{CONTEXT_HINT_KEY}' and the"
                f" env's {'do not' if self.with_hint else 'do'} (the guidance layer, ContextGuidanceVecEnv, adds it)"
            )
        super().__init__(venv, observation_space=policy.observation_space)
        self.policy = policy
        self.source = get_segment_source(segment_source)
        self.belief_mode = belief_mode
        self.episode_buffer = episode_buffer
        self.logger = logger
        self.on_belief = on_belief
        self.generator = torch.Generator(device=policy.device).manual_seed(0 if seed is None else seed)
        self.estimator = policy.make_estimator(venv.num_envs, segment_source=self.source, context_prior=context_prior)
        # the sources that infer the segmentation draw the ELBO's from the rollout's own posteriors;
        # the recorded columns: the cap, else grown with the longest episode in progress
        width = (self.estimator.max_segment_length or _UNCAPPED_WIDTH) if self.source.records_posterior else None
        self.recorder = EpisodeRecorder(venv.num_envs, policy.vae.obs_dim, policy.vae.action_dim, posterior_width=width)
        self._previous_obs = torch.zeros(venv.num_envs, policy.vae.obs_dim, device=policy.device)
        self._actions = torch.zeros(venv.num_envs, policy.vae.action_dim, device=policy.device)
        # the belief mean each env's policy acted on (the bonus scores the next transition under it)
        self.last_transition: Optional[Transition] = None
        self._acted_mean = torch.zeros(venv.num_envs, policy.vae.latent_dim, device=policy.device)

    @staticmethod
    def _read_infos(infos: List[dict], default_start: np.ndarray) -> StepInfo:
        """The per-env fields of the step's infos, read in one pass.

        :param infos: one info dict per env
        :param default_start: ``(n_envs,)`` bool, the segment start of an env whose info has none
        """
        n_envs = len(infos)
        segment_start, true_length = np.empty(n_envs, dtype=bool), np.empty(n_envs, dtype=np.int64)
        contexts, latents = [], []
        for env, info in enumerate(infos):
            truth = truth_of(info)  # the same reading of the info contract as every trace's
            if truth is None:
                truth = (default_start[env], 0, np.zeros(1, np.float32))
            segment_start[env], true_length[env] = truth[0], truth[1]
            latents.append(np.asarray(truth[2], dtype=np.float32))
            if "context" not in info:
                contexts = None  # the context source needs every env's
            elif contexts is not None:
                contexts.append(np.asarray(info["context"], dtype=np.float32).reshape(-1))
        return StepInfo(
            contexts=None if contexts is None else torch.as_tensor(np.stack(contexts)),
            segment_start=segment_start,
            true_length=true_length,
            latent_context=np.stack(latents),
        )

    def _policy_observation(
        self, obs: Dict[str, np.ndarray], mean: torch.Tensor, logvar: torch.Tensor
    ) -> Dict[str, np.ndarray]:
        """The policy's observation (:meth:`SeCBADPolicy.policy_observation`) as numpy, with the
        guidance layer's context hint where there is one."""
        hint = torch.as_tensor(np.asarray(obs[CONTEXT_HINT_KEY]), device=self.policy.device) if self.with_hint else None
        # the env's own dtypes are kept (the rollout buffer stores what the env gives)
        states = torch.as_tensor(np.asarray(obs[OBSERVATION_KEY]), device=self.policy.device)
        previous_reward = torch.as_tensor(np.asarray(obs[PREVIOUS_REWARD_KEY]), device=self.policy.device)
        observation = self.policy.policy_observation(states, previous_reward, mean, logvar, hint)
        return {key: value.cpu().numpy() for key, value in observation.items()}

    # ------------------------------------------------------------------ episode recording
    def _record_rows(self, mask: np.ndarray, states: torch.Tensor, info: StepInfo):
        """Append the step's row (state, context, true segment, estimate) to the masked envs' episodes."""
        envs = np.flatnonzero(mask)
        posterior = None
        if self.recorder.records_posterior:
            self.recorder.fit_posterior_width(self.estimator.longest_possible)
            posterior = tuple(values.cpu().numpy() for values in self.estimator.posterior_slots())
        self.recorder.append(
            envs,
            obs=states.cpu().numpy(),
            contexts=None if info.contexts is None else info.contexts.numpy(),
            segment_start=info.segment_start,
            true_length=info.true_length,
            map_length=self.estimator.map_length().cpu().numpy(),
            latent_context=info.latent_context,
            posterior=posterior,
        )

    def _finish_episode(self, env: int, guided: bool) -> None:
        """Hand the finished episode of ``env`` to the VAE buffer (unless ``guided``); its trace stays
        with the recorder for the detection statistics (:class:`~sb3_secbad.ppo.callbacks.RolloutBeliefCallback`)."""
        episode = self.recorder.finish(env)
        if not guided:  # the guided agent's behaviour gives the context away: not VAE data
            segmentation = None
            if self.recorder.records_posterior:
                # on the generator's device (the policy's): a CUDA generator cannot draw from CPU tensors
                posteriors = torch.as_tensor(episode["posterior"], device=self.policy.device)
                posteriors = posteriors.unsqueeze(1).expand(-1, _SEGMENTATION_DRAWS, -1)
                segmentation = sample_segmentation(posteriors, self.estimator.hazard, generator=self.generator)
                segmentation = segmentation.T.cpu().numpy()
            self.episode_buffer.add(
                EpisodeRecord(
                    obs=episode["obs"],
                    actions=episode["actions"],
                    rewards=episode["rewards"],
                    contexts=episode["contexts"],
                    segment_start=episode["segment_start"],
                    segmentation=segmentation,
                )
            )

    def _record_mean(self, key: str, value: float) -> None:
        """Add ``value`` to the mean the SB3 logger keeps for ``key`` until its next dump."""
        if self.logger is not None:
            self.logger.record_mean(key, value)

    def reset(self) -> Dict[str, np.ndarray]:
        obs = self.venv.reset()
        states = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32, device=self.policy.device)
        everyone = np.ones(self.num_envs, dtype=bool)
        info = self._read_infos(reset_infos(self.venv), default_start=everyone)
        contexts = info.contexts
        self.estimator.restart(torch.as_tensor(everyone, device=self.estimator.device), context=contexts)
        self.recorder.restart()
        self._record_rows(everyone, states, info)
        self._previous_obs = states
        mean, logvar = self.estimator.belief(self.belief_mode, self.generator)
        self._acted_mean = mean  # the bonus of the next transition scores it under this belief
        return self._policy_observation(obs, mean, logvar)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = self.policy.action_features(actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        states = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32, device=self.policy.device)
        previous_reward = np.asarray(obs[PREVIOUS_REWARD_KEY], dtype=np.float32).reshape(-1).copy()
        arrived = states.clone()
        # the last observation of each episode that ended (read once: the transition, then the
        # policy's version of it for PPO's bootstrap)
        terminals = {env: infos[env].get("terminal_observation") for env in np.flatnonzero(dones)}
        for env, terminal in terminals.items():
            if terminal is not None:
                arrived[env] = torch.as_tensor(terminal[OBSERVATION_KEY], dtype=torch.float32)
                previous_reward[env] = float(np.asarray(terminal[PREVIOUS_REWARD_KEY]).reshape(-1)[0])
        # a NaN or inf would poison the estimator and the VAE buffer for good: stop at the source
        check_finite_array(f"rollout observation['{OBSERVATION_KEY}']", obs[OBSERVATION_KEY])
        check_finite_array(f"rollout observation['{PREVIOUS_REWARD_KEY}'] (incl. terminal observations)", previous_reward)
        if dones.any():
            check_finite_array("rollout terminal_observation", arrived.cpu())
        step_info = self._read_infos(infos, default_start=self.recorder.steps == 0)
        contexts = step_info.contexts
        #: the transition this step absorbs, with the belief mean the policy acted on before it
        self.last_transition = Transition(
            self._previous_obs,
            self._actions,
            torch.as_tensor(previous_reward, device=self.policy.device),
            arrived,
            self._acted_mean,
        )
        with torch.no_grad():
            self.estimator.step(
                self._previous_obs,
                self._actions,
                torch.as_tensor(previous_reward, device=self.policy.device),
                arrived,
                context=contexts,
                segment_start=torch.from_numpy(step_info.segment_start),
                generator=self.generator,
            )
            mean, logvar = self.estimator.belief(self.belief_mode, self.generator)
            if self.on_belief is not None:
                self.on_belief(mean, logvar, arrived)
        self._record_mean(
            f"rollout_{self.source.name}_posterior/posterior_entropy", float(self.estimator.posterior_entropy().mean())
        )
        # the action and reward of the row of s_{t-1}, then the row of s_t
        self.recorder.complete_last_rows(self._actions.cpu().numpy(), previous_reward)
        self._record_rows(np.ones(self.num_envs, dtype=bool), arrived, step_info)
        done_mask = np.asarray(dones, dtype=bool)
        if done_mask.any():
            for env, terminal in terminals.items():
                if terminal is not None:
                    single = {key: np.asarray(value)[None] for key, value in terminal.items()}
                    augmented = self._policy_observation(single, mean[env : env + 1], logvar[env : env + 1])
                    infos[env]["terminal_observation"] = {key: value[0] for key, value in augmented.items()}
                self._finish_episode(env, guided=bool(infos[env].get(GUIDED_EPISODE_KEY, False)))
            reset_info = self._read_infos(reset_infos(self.venv), default_start=self.recorder.steps == 0)
            reset_contexts = reset_info.contexts
            self.estimator.restart(torch.as_tensor(done_mask, device=self.estimator.device), context=reset_contexts)
            self._record_rows(done_mask, states, reset_info)
            mean, logvar = self.estimator.belief(self.belief_mode, self.generator)
        self._previous_obs = states
        self._acted_mean = mean  # the bonus of the next transition scores it under this belief
        return self._policy_observation(obs, mean, logvar), rewards, dones, infos
