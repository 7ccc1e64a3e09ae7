"""The SB3 layer: SeCBADPPO, its policy, the rollout wrapper, the VAE episode buffer and callbacks."""

from sb3_secbad.ppo.belief_vec_env import BeliefVecEnv
from sb3_secbad.ppo.buffers import EpisodeBuffer, EpisodeRecord
from sb3_secbad.ppo.callbacks import TrajectoryDetectionCallback
from sb3_secbad.ppo.policies import BeliefFeaturesExtractor, BeliefState, SeCBADPolicy
from sb3_secbad.ppo.secbad_ppo import SeCBADPPO, VariBADPPO

__all__ = [
    "BeliefFeaturesExtractor",
    "BeliefState",
    "BeliefVecEnv",
    "EpisodeBuffer",
    "EpisodeRecord",
    "SeCBADPPO",
    "SeCBADPolicy",
    "TrajectoryDetectionCallback",
    "VariBADPPO",
]
