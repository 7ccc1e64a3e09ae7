"""The reward-error exploration bonus, a rollout layer of its own over :class:`BeliefVecEnv`.

``w (r_{t-1} - r_hat)^2`` is added to the reward PPO learns from, where ``r_hat`` is the reward
decoder's prediction of the transition's reward under the belief mean the policy acted on (HyperX's
VAE-error bonus, Zintgraf et al. 2021): where the belief cannot yet explain the reward (an agent that
moves while the direction is unknown) the bonus pays for gathering the data the VAE learns from. The
belief layer below records the env's own rewards (the episodes, the VAE and the Monitor keep them);
this layer only changes what SB3's rollout buffer stores.
"""

from typing import Optional

import numpy as np
import torch
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_secbad.ppo.belief_vec_env import BeliefVecEnv


class ExplorationBonusVecEnv(VecEnvWrapper):
    """Adds the exploration bonus to the rewards of a :class:`BeliefVecEnv` (the module docstring).

    :param venv: the belief layer (its :attr:`BeliefVecEnv.last_transition` is what the bonus scores)
    :param schedule: the bonus weight ``w`` against the remaining progress (SB3's convention, 1 at
        the start); fixed per rollout by :meth:`start_rollout`
    :param logger: the SB3 logger the mean bonus per step goes to (``record_mean``)
    """

    def __init__(self, venv: BeliefVecEnv, schedule: Schedule, logger: Optional[Logger] = None):
        if not isinstance(venv, BeliefVecEnv):
            raise ValueError(f"venv: expected the BeliefVecEnv whose transitions the bonus scores, got {type(venv).__name__}")
        if venv.policy.vae.reward_decoder is None:
            raise ValueError("exploration_bonus: the reward-error bonus needs the reward decoder (decode_reward=True)")
        super().__init__(venv)
        self.schedule = schedule
        self.logger = logger
        #: weight of the bonus in this rollout
        self.exploration_weight = float(schedule(1.0))

    def start_rollout(self, progress_remaining: float) -> None:
        """Fix the weight of the rollout that starts now.

        :param progress_remaining: 1 at the start of training, 0 at its end
        """
        self.exploration_weight = float(self.schedule(progress_remaining))

    def reset(self):
        return self.venv.reset()

    @torch.no_grad()
    def bonus(self) -> np.ndarray:
        """``exploration_weight * (r - r_hat)^2`` per env for the transition the belief layer just
        absorbed, under the belief mean the policy acted on before it."""
        transition = self.venv.last_transition
        vae = self.venv.policy.vae
        predicted = vae.reward_mean(transition.previous_obs, transition.actions, transition.arrived, transition.acted_mean)
        bonus = (self.exploration_weight * (transition.rewards - predicted) ** 2).cpu().numpy()
        if self.logger is not None:
            self.logger.record_mean("belief/exploration_bonus", float(bonus.mean()))
        return bonus

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        if self.exploration_weight > 0:
            rewards = np.asarray(rewards, dtype=np.float32) + self.bonus().astype(np.float32)
        return obs, rewards, dones, infos
