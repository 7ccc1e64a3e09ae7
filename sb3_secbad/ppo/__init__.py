"""The SB3 layer: SeCBADPPO, VariBADPPO, FANSPPO and DynaMITEPPO, their policy, the rollout wrapper, the VAE buffer,
callbacks."""

from sb3_secbad.ppo.belief_vec_env import BeliefVecEnv
from sb3_secbad.ppo.buffers import EpisodeBuffer, EpisodeRecord
from sb3_secbad.ppo.callbacks import CodebookCallback, TrajectoryDetectionCallback
from sb3_secbad.ppo.policies import BeliefFeaturesExtractor, BeliefState, SeCBADPolicy
from sb3_secbad.ppo.secbad_ppo import FANSPPO, DynaMITEPPO, SeCBADPPO, VariBADPPO

__all__ = [
    "BeliefFeaturesExtractor",
    "BeliefState",
    "BeliefVecEnv",
    "CodebookCallback",
    "DynaMITEPPO",
    "FANSPPO",
    "EpisodeBuffer",
    "EpisodeRecord",
    "SeCBADPPO",
    "SeCBADPolicy",
    "TrajectoryDetectionCallback",
    "VariBADPPO",
]
