"""Equal settings: for every env, the zoo YAMLs give every algorithm the same PPO settings, budget,
normalisation and networks, and the SeCBAD family the same belief-model settings.

Each setting is resolved to the value the algorithm really trains with (the YAML entry, else the
algorithm's or policy's constructor default), so an entry that leaves a key out is compared through
its default: SeCBADPPO's defaults (the paper's) differ from SB3 PPO's.
"""

import inspect

import numpy as np
import pytest
import torch as th
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from sb3_secbad import FANSPPO, DynaMITEPPO, SeCBADPPO, VariBADPPO
from sb3_secbad.ppo import SeCBADPolicy
from sb3_secbad.zoo import ZOO_CONFIGS

CONFIGS = ZOO_CONFIGS
CLASSES = {
    "secbad_ppo": SeCBADPPO,
    "varibad_ppo": VariBADPPO,
    "fans_ppo": FANSPPO,
    "dynamite_ppo": DynaMITEPPO,
    "ppo": PPO,
    "oracle_ppo": PPO,
    "recurrent_ppo": RecurrentPPO,
}
BELIEF_FAMILY = ("secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo")

PPO_KEYS = (
    "n_timesteps",
    "n_envs",
    "learning_rate",
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
)
NETWORK_KEYS = ("net_arch", "activation_fn", "log_std_init")
BELIEF_KEYS = (
    "latent_dim",
    "decoder_noise",
    "decode_state",
    "decode_reward",
    "decode_context",
    "vae_kwargs",
    "vae_learning_rate",
    "vae_buffer_size",
    "vae_batch_size",
    "vae_updates",
    "n_elbo",
    "n_decode",
    "kl_weight",
    "decode_future",
    "decode_current",
)

#: the only differences allowed, each with its reason
EXCEPTIONS = {
    # RecurrentPPO is about 9x slower per step on 2 cores: its budget is cut, and the results pages
    # mark it as a shorter budget
    ("recurrent_ppo", "n_timesteps"),
}


def load_configs():
    return {algo: yaml.load((CONFIGS / f"{algo}.yml").read_text(), Loader=yaml.UnsafeLoader) for algo in CLASSES}


def constructor_default(cls, key):
    for klass in cls.__mro__:
        parameters = inspect.signature(klass.__init__).parameters if "__init__" in vars(klass) else {}
        if key in parameters and parameters[key].default is not inspect.Parameter.empty:
            return parameters[key].default
    raise KeyError(f"{cls.__name__} has no default for {key}")


def policy_settings(entry):
    """net_arch, activation and initial log-std that the entry's policy is built with."""
    kwargs = entry.get("policy_kwargs", {})
    if isinstance(kwargs, str):  # rl-zoo3 evaluates it with nn, th and np in scope
        kwargs = eval(kwargs, {"nn": nn, "th": th, "np": np})
    if entry["policy"] == "SeCBADPolicy":
        defaults = {
            "net_arch": dict(pi=[128, 128], vf=[128, 128]),
            "activation_fn": constructor_default(SeCBADPolicy, "activation_fn"),
        }
    else:  # SB3's MlpPolicy / MlpLstmPolicy: [64, 64] for both heads, tanh
        defaults = {"net_arch": dict(pi=[64, 64], vf=[64, 64]), "activation_fn": nn.Tanh}
    defaults["log_std_init"] = constructor_default(ActorCriticPolicy, "log_std_init")
    settings = {**defaults, **{key: kwargs[key] for key in NETWORK_KEYS if key in kwargs}}
    if isinstance(settings["net_arch"], list):
        settings["net_arch"] = dict(pi=settings["net_arch"], vf=settings["net_arch"])
    return settings


def normalisation(algo, entry):
    """(states normalised, rewards normalised): VecNormalize's norm_obs for the baselines,
    ``normalize_states`` for the SeCBAD family (which refuses norm_obs)."""
    normalize = entry.get("normalize", False)
    if isinstance(normalize, str):
        normalize = eval(normalize)
    if normalize is True:
        normalize = {"norm_obs": True, "norm_reward": True}
    normalize = normalize or {"norm_obs": False, "norm_reward": False}
    states = bool(normalize.get("norm_obs", True))
    if algo in BELIEF_FAMILY:
        assert not states, f"{algo}: VecNormalize(norm_obs=True) is refused by the belief model"
        states = bool(entry.get("normalize_states", constructor_default(CLASSES[algo], "normalize_states")))
    return states, bool(normalize.get("norm_reward", True))


def resolved(algo, entry, keys):
    cls = CLASSES[algo]
    values = {}
    for key in keys:
        if key in entry:
            values[key] = entry[key]
        elif key == "n_envs":
            values[key] = 1  # rl-zoo3's default
        else:
            values[key] = constructor_default(cls, key)
        if isinstance(values[key], (int, float)) and not isinstance(values[key], bool):
            values[key] = float(values[key])
    return values


def env_ids():
    return sorted(set().union(*(config.keys() for config in load_configs().values())))


def differences(group, keys):
    """``(key, {algo: value})`` for every key on which the algorithms of ``group`` disagree."""
    found = []
    for key in keys:
        values = {algo: settings[key] for algo, settings in group.items() if (algo, key) not in EXCEPTIONS}
        if len({repr(value) for value in values.values()}) > 1:
            found.append((key, values))
    return found


@pytest.mark.parametrize("env_id", env_ids())
def test_every_algorithm_has_the_same_ppo_settings(env_id):
    configs = load_configs()
    present = {algo: config[env_id] for algo, config in configs.items() if env_id in config}
    assert set(present) == set(CLASSES), f"{env_id}: no entry for {sorted(set(CLASSES) - set(present))}"
    settings = {}
    for algo, entry in present.items():
        settings[algo] = {
            **resolved(algo, entry, PPO_KEYS),
            **policy_settings(entry),
            "normalisation": normalisation(algo, entry),
        }
    assert differences(settings, PPO_KEYS + NETWORK_KEYS + ("normalisation",)) == []


@pytest.mark.parametrize("env_id", env_ids())
def test_the_belief_family_has_the_same_belief_model(env_id):
    configs = load_configs()
    settings = {algo: resolved(algo, configs[algo][env_id], BELIEF_KEYS) for algo in BELIEF_FAMILY}
    assert differences(settings, BELIEF_KEYS) == []


def test_a_differing_setting_is_found():
    """The comparison itself: a changed learning rate, a missing key that resolves to another
    default, and another net_arch are each reported."""
    entry = {"policy": "MlpPolicy", "n_timesteps": 1e6, "learning_rate": 7e-4}
    ppo = {**resolved("ppo", entry, PPO_KEYS), **policy_settings(entry)}
    tuned = {**resolved("ppo", {**entry, "learning_rate": 3e-4}, PPO_KEYS), **policy_settings(entry)}
    assert [key for key, _ in differences({"ppo": ppo, "oracle_ppo": tuned}, PPO_KEYS)] == ["learning_rate"]
    # SeCBADPPO's default gamma is the paper's 0.97, SB3 PPO's 0.99: leaving it out differs
    secbad = resolved("secbad_ppo", {"n_timesteps": 1e6, "learning_rate": 7e-4}, PPO_KEYS)
    keys = [key for key, _ in differences({"ppo": ppo, "secbad_ppo": secbad}, PPO_KEYS)]
    assert "gamma" in keys and "learning_rate" not in keys
    wide = policy_settings({"policy": "MlpPolicy", "policy_kwargs": "dict(net_arch=[256, 256])"})
    assert [key for key, _ in differences({"ppo": ppo, "oracle_ppo": {**ppo, **wide}}, NETWORK_KEYS)] == ["net_arch"]
