"""sb3-secbad: SeCBAD (NeurIPS 2022) for Stable-Baselines3."""

from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO

from sb3_secbad.ppo import SeCBADPolicy, SeCBADPPO, VariBADPPO
from sb3_secbad.version import __version__

#: algorithm name -> class, for train.py / evaluate.py (rl-zoo3 style). ``oracle_ppo`` is PPO on
#: observations that include the latent context (``envs.OracleContextObservation`` in its YAML).
ALGOS = {
    "secbad_ppo": SeCBADPPO,
    "varibad_ppo": VariBADPPO,
    "oracle_ppo": PPO,
    "ppo": PPO,
    "recurrent_ppo": RecurrentPPO,
}

__all__ = ["ALGOS", "SeCBADPPO", "SeCBADPolicy", "VariBADPPO", "__version__"]
