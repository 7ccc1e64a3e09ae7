"""The rollout side of SeCBAD: a VecEnv wrapper that runs the training estimator.

SeCBADPPO wraps its training env in :class:`BeliefVecEnv`, so that SB3's own ``collect_rollouts``
runs unchanged: every observation it sees (and stores in the rollout buffer, and bootstraps from at
time-outs) already holds the normalised belief ``b_t``. On each step the wrapper

1. feeds the transition ``(s_{t-1}, a_{t-1}, r_{t-1}, s_t)`` of every env to the estimator (for a
   finished episode: its terminal observation, whose belief is written back into
   ``info["terminal_observation"]``), with ``info["context"]`` / ``info["segment_start"]`` for the
   ``context`` / ``oracle`` segment sources, then restarts the estimator where an episode ended;
2. records the episode (states, executed actions, rewards, contexts, true segment starts, and for
   the ``trajectory`` source a segmentation drawn from the estimator's posteriors) and hands
   complete episodes to the VAE buffer;
3. keeps segment-detection statistics of finished episodes for logging.

The reward the VAE sees is ``previous_reward`` from the observation (the env's own reward, also under
``VecNormalize(norm_reward=True)``).
"""

from typing import Dict, List, Optional

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_secbad.inference import sample_segmentation, segment_detection_metrics
from sb3_secbad.ppo.buffers import EpisodeBuffer, EpisodeRecord
from sb3_secbad.ppo.policies import BELIEF_KEY, OBSERVATION_KEY, PREVIOUS_REWARD_KEY, SeCBADPolicy


class BeliefVecEnv(VecEnvWrapper):
    """Adds the rollout estimator's belief to every observation and records episodes.

    :param venv: the training env (observations from ``PreviousRewardObservation``)
    :param policy: the policy (VAE, normaliser, estimator settings)
    :param segment_source: what drives the rollout segmentation
    :param belief_mode: ``"sample"``, ``"map"`` or ``"mixture"``
    :param episode_buffer: where complete episodes go
    :param context_prior: the conjugate context model's ``(mean, std, noise_std)`` (``context`` source)
    :param seed: seed of the estimator's random draws
    """

    def __init__(
        self,
        venv: VecEnv,
        policy: SeCBADPolicy,
        segment_source: str,
        belief_mode: str,
        episode_buffer: EpisodeBuffer,
        context_prior=None,
        seed: Optional[int] = None,
    ):
        super().__init__(venv, observation_space=policy.observation_space)
        self.policy = policy
        self.segment_source = segment_source
        self.belief_mode = belief_mode
        self.episode_buffer = episode_buffer
        self.generator = torch.Generator(device=policy.device).manual_seed(0 if seed is None else seed)
        self.estimator = policy.make_estimator(venv.num_envs, segment_source=segment_source, context_prior=context_prior)
        self._track_posterior = segment_source == "trajectory"
        self._posterior_width = self.estimator.filter.max_segment_length
        self._previous_obs = torch.zeros(venv.num_envs, policy.vae.obs_dim, device=policy.device)
        self._actions = torch.zeros(venv.num_envs, policy.vae.action_dim, device=policy.device)
        self._records: List[Dict[str, list]] = [self._empty_record() for _ in range(venv.num_envs)]
        self.finished_metrics: List[Dict[str, np.ndarray]] = []
        self.entropy_sum, self.entropy_count = 0.0, 0

    @staticmethod
    def _empty_record() -> Dict[str, list]:
        return {key: [] for key in ("obs", "actions", "rewards", "contexts", "segment_start", "true_length", "map_length", "posterior")}

    def _reset_infos(self) -> List[dict]:
        return list(getattr(self.venv.unwrapped, "reset_infos", [{} for _ in range(self.num_envs)]))

    @staticmethod
    def _context(infos: List[dict]) -> Optional[torch.Tensor]:
        if any("context" not in info for info in infos):
            return None
        return torch.as_tensor(np.stack([np.asarray(info["context"], dtype=np.float32).reshape(-1) for info in infos]))

    def _augment(self, obs: Dict[str, np.ndarray], mean: torch.Tensor, logvar: torch.Tensor) -> Dict[str, np.ndarray]:
        features = self.policy.belief_features(mean, logvar).cpu().numpy()
        return {**obs, BELIEF_KEY: features}

    def _begin_episodes(self, mask: np.ndarray, states: torch.Tensor, infos: List[dict]) -> None:
        """Start records and restart the estimator for the masked envs, from their first observation."""
        contexts = self._context(infos)
        self.estimator.restart(torch.as_tensor(mask, device=self.estimator.device), context=contexts)
        map_length = self.estimator.map_length()
        for env in np.flatnonzero(mask):
            record = self._records[env] = self._empty_record()
            self._append_row(record, states[env], infos[env], int(map_length[env]), env)

    def _append_row(self, record: Dict[str, list], state: torch.Tensor, info: dict, map_length: int, env: int) -> None:
        record["obs"].append(state.cpu().numpy())
        record["contexts"].append(np.asarray(info.get("context", np.zeros(0)), dtype=np.float32).reshape(-1))
        record["segment_start"].append(bool(info.get("segment_start", len(record["obs"]) == 1)))
        record["true_length"].append(int(info.get("segment_length", 0)))
        record["map_length"].append(map_length)
        if self._track_posterior:
            record["posterior"].append(self._dense_posterior(env))

    def _dense_posterior(self, env: int) -> np.ndarray:
        width = self._posterior_width or 1000
        return self.estimator.filter.dense_posterior(width)[env].cpu().numpy()

    def _finish_episode(self, env: int) -> None:
        record = self._records[env]
        steps = len(record["obs"])
        record["actions"].append(np.zeros(self.policy.vae.action_dim, np.float32))
        record["rewards"].append(0.0)
        segmentation = None
        if self._track_posterior:
            posteriors = torch.as_tensor(np.stack(record["posterior"])).unsqueeze(1)
            segmentation = sample_segmentation(posteriors, self.estimator.filter.hazard, generator=None)[:, 0].numpy()
        self.episode_buffer.add(
            EpisodeRecord(
                obs=np.stack(record["obs"]).astype(np.float32),
                actions=np.stack(record["actions"][:steps]).astype(np.float32),
                rewards=np.asarray(record["rewards"][:steps], np.float32),
                contexts=np.stack(record["contexts"]).astype(np.float32),
                segment_start=np.asarray(record["segment_start"], bool),
                segmentation=segmentation,
            )
        )
        if all(length > 0 for length in record["true_length"]):
            self.finished_metrics.append(
                {key: np.asarray(record[key]) for key in ("segment_start", "map_length", "true_length")}
            )

    def pop_detection_metrics(self, tolerance: int = 5) -> Optional[Dict[str, float]]:
        """Detection metrics over the episodes finished since the last call (``None`` if none),
        with the mean posterior entropy over the steps since then."""
        if not self.finished_metrics:
            return None
        metrics = {"f1": [], "mean_delay": [], "false_alarms_per_100": [], "map_accuracy": []}
        for episode in self.finished_metrics:
            result = segment_detection_metrics(episode["segment_start"], episode["map_length"], episode["true_length"], tolerance)
            for key in metrics:
                metrics[key].append(result[key])
        summary = {key: float(np.nanmean(values)) if not np.all(np.isnan(values)) else float("nan") for key, values in metrics.items()}
        summary["posterior_entropy"] = self.entropy_sum / max(self.entropy_count, 1)
        self.finished_metrics, self.entropy_sum, self.entropy_count = [], 0.0, 0
        return summary

    def reset(self) -> Dict[str, np.ndarray]:
        obs = self.venv.reset()
        states = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32, device=self.policy.device)
        self._begin_episodes(np.ones(self.num_envs, dtype=bool), states, self._reset_infos())
        self._previous_obs = states
        return self._augment(obs, *self.estimator.belief(self.belief_mode, self.generator))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = self.policy.action_features(actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        states = torch.as_tensor(obs[OBSERVATION_KEY], dtype=torch.float32, device=self.policy.device)
        previous_reward = np.asarray(obs[PREVIOUS_REWARD_KEY], dtype=np.float32).reshape(-1).copy()
        arrived = states.clone()
        for env in np.flatnonzero(dones):
            terminal = infos[env].get("terminal_observation")
            if terminal is not None:
                arrived[env] = torch.as_tensor(terminal[OBSERVATION_KEY], dtype=torch.float32)
                previous_reward[env] = float(np.asarray(terminal[PREVIOUS_REWARD_KEY]).reshape(-1)[0])
        segment_start = torch.as_tensor([bool(info.get("segment_start", False)) for info in infos])
        with torch.no_grad():
            self.estimator.step(
                self._previous_obs, self._actions, torch.as_tensor(previous_reward, device=self.policy.device), arrived,
                context=self._context(infos), segment_start=segment_start, generator=self.generator,
            )
            mean, logvar = self.estimator.belief(self.belief_mode, self.generator)
            self.policy.belief_normalizer.update(torch.cat([mean, logvar], dim=-1))
        self.entropy_sum += float(self.estimator.posterior_entropy().sum())
        self.entropy_count += self.num_envs
        map_length = self.estimator.map_length()
        for env in range(self.num_envs):
            record = self._records[env]
            record["actions"].append(self._actions[env].cpu().numpy())
            record["rewards"].append(float(previous_reward[env]))
            self._append_row(record, arrived[env], infos[env], int(map_length[env]), env)
            if dones[env]:
                terminal = infos[env].get("terminal_observation")
                if terminal is not None:
                    infos[env]["terminal_observation"] = {
                        **terminal, BELIEF_KEY: self.policy.belief_features(mean[env : env + 1], logvar[env : env + 1])[0].cpu().numpy()
                    }
                self._finish_episode(env)
        if dones.any():
            self._begin_episodes(np.asarray(dones, dtype=bool), states, self._reset_infos())
            mean, logvar = self.estimator.belief(self.belief_mode, self.generator)
        self._previous_obs = states
        return self._augment(obs, mean, logvar), rewards, dones, infos
