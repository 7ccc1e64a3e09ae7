"""Long learning check (excluded by default; run with ``python -m pytest -m slow``, about 10 min)."""

import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import envs
from sb3_secbad import SeCBADPPO

SETTINGS = dict(
    learning_rate=7e-4,
    n_steps=256,
    batch_size=512,
    n_epochs=4,
    gamma=0.97,
    gae_lambda=0.9,
    clip_range=0.1,
    ent_coef=0.01,
    vf_coef=0.5,
    max_grad_norm=0.5,
    seed=0,
)


@pytest.mark.slow
def test_secbad_beats_ppo_on_cheetah_dir():
    """Directions flip between segments: PPO cannot do better than standing still; SeCBAD learns to
    run the current way (seed 0 reached about 290 at 600k steps here, PPO about -20)."""
    wrap = envs.PreviousRewardObservation
    secbad = SeCBADPPO("SeCBADPolicy", make_vec_env("SeCBAD-CheetahDir-v0", n_envs=8, seed=0, wrapper_class=wrap), **SETTINGS)
    secbad.learn(600_000)
    secbad_return, _ = evaluate_policy(
        secbad,
        make_vec_env("SeCBAD-CheetahDir-v0", n_envs=5, seed=1000, wrapper_class=wrap),
        n_eval_episodes=10,
        deterministic=True,
    )
    policy_kwargs = dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), activation_fn=torch.nn.Tanh)
    ppo = PPO("MlpPolicy", make_vec_env("SeCBAD-CheetahDir-v0", n_envs=8, seed=0), policy_kwargs=policy_kwargs, **SETTINGS)
    ppo.learn(600_000)
    ppo_return, _ = evaluate_policy(
        ppo, make_vec_env("SeCBAD-CheetahDir-v0", n_envs=5, seed=1000), n_eval_episodes=10, deterministic=True
    )
    assert secbad_return > 100.0
    assert secbad_return > ppo_return + 50.0
