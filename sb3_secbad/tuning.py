"""Optuna samplers for rl-zoo3's ``-optimize`` (registered by ``train.py``).

Each has rl-zoo3's sampler signature ``(trial, n_actions, n_envs, additional_args) -> dict`` and
returns constructor arguments. Shared studies across machines work through rl-zoo3's
``--storage`` and ``--study-name``.
"""

from typing import Any, Dict

import optuna

from sb3_secbad.belief.vae import DECODER_NOISE


def sample_secbad_ppo_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> Dict[str, Any]:
    """PPO settings around the paper's, plus the belief model's main knobs."""
    n_steps = trial.suggest_categorical("n_steps", [128, 256, 512])
    batch_size = trial.suggest_categorical("batch_size", [128, 256, 512])
    params = {
        "n_steps": n_steps,
        "batch_size": min(batch_size, n_steps * n_envs),
        "n_epochs": trial.suggest_categorical("n_epochs", [2, 4, 8]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 2e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.97, 0.99]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-4, 2e-2, log=True),
        "kl_weight": trial.suggest_float("kl_weight", 1e-2, 1.0, log=True),
        "vae_learning_rate": trial.suggest_float("vae_learning_rate", 1e-4, 3e-3, log=True),
        "latent_dim": trial.suggest_categorical("latent_dim", [5, 10]),
        "decoder_noise": trial.suggest_categorical("decoder_noise", list(DECODER_NOISE)),
    }
    return params


def sample_secbad_specific_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> Dict[str, Any]:
    """:func:`sample_secbad_ppo_params` plus the number of kept candidates."""
    params = sample_secbad_ppo_params(trial, n_actions, n_envs, additional_args)
    params["top_k"] = trial.suggest_categorical("top_k", [16, 32, 64])
    return params


#: algorithm name -> sampler
SAMPLERS = {
    "secbad_ppo": sample_secbad_specific_params,
    "varibad_ppo": sample_secbad_ppo_params,
    "fans_ppo": sample_secbad_ppo_params,
    "dynamite_ppo": sample_secbad_ppo_params,
}
