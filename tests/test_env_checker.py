"""Custom envs: the piecewise-context wrapper and the checker of what SeCBAD reads from an env."""

import json

import gymnasium as gym
import numpy as np
import pytest

import envs
from sb3_secbad import SeCBADPPO, check_context_env, check_context_env_or_raise
from sb3_secbad.inference import ClippedNormalHazard


def set_mass(env, context):
    env.m = float(context[0])


def pendulum(**kwargs):
    options = dict(segment_distribution="fixed", segment_params={"length": 7})
    options.update(kwargs)
    return envs.PiecewiseContextWrapper(gym.make("Pendulum-v1"), gym.spaces.Box(0.5, 2.0, (1,)), set_mass, **options)


def test_the_wrapper_writes_the_info_contract_and_applies_each_context():
    env = pendulum(noise_std=0.01)
    _, info = env.reset(seed=3)
    starts, lengths, latents = [info["segment_start"]], [info["segment_length"]], [info["latent_context"]]
    for _ in range(30):
        _, _, _, _, info = env.step(env.action_space.sample())
        # the wrapped env runs with the step's noisy context, which the info reports
        assert env.unwrapped.m == pytest.approx(float(info["context"][0]))
        assert abs(info["context"][0] - info["latent_context"][0]) < 0.1
        starts.append(info["segment_start"])
        lengths.append(info["segment_length"])
        latents.append(info["latent_context"])
    assert np.flatnonzero(starts).tolist() == [0, 7, 14, 21, 28]  # fixed segments of 7 steps
    assert lengths[:9] == [1, 2, 3, 4, 5, 6, 7, 1, 2]
    latents = np.array(latents)[:, 0]
    assert ((0.5 <= latents) & (latents <= 2.0)).all() and len(np.unique(latents)) == 5
    assert env.segment_spec == {"name": "fixed", "length": 7}
    assert env.change_spec == {"threshold": 0.0, "period": None}
    np.testing.assert_allclose(env.context_prior["mean"], [1.25])
    np.testing.assert_allclose(env.context_prior["std"], [1.5 / np.sqrt(12.0)])
    # the same seed, the same segments; the wrapped env's own draws are untouched by the wrapper's
    again = pendulum(noise_std=0.01)
    observation, info = again.reset(seed=3)
    plain, _ = gym.make("Pendulum-v1").reset(seed=3)
    np.testing.assert_array_equal(observation, plain)
    assert info["latent_context"][0] == latents[0]


def test_the_gain_pendulum_applies_its_motor_gain():
    """SeCBAD-PendulumGain-v0: the motor gain is sign(c) (0.75 + 0.5 |c|) of the step's context,
    and a step with gain g and torque u is Pendulum's own step with torque g u (clipped after)."""
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    assert [envs.piecewise.motor_gain(np.array([c])) for c in (-1.0, -0.5, 0.5, 1.0, 0.0)] == [-1.25, -1.0, 1.0, 1.25, 0.75]
    env = gym.make("SeCBAD-PendulumGain-v0")
    reference = PendulumEnv()
    _, info = env.reset(seed=4)
    reference.reset(seed=4)
    env.action_space.seed(4)
    signs = set()
    for _ in range(200):
        action = env.action_space.sample()
        observation, reward, _, _, info = env.step(action)
        gain = env.unwrapped.gain  # the step's context, applied before the transition
        assert gain == pytest.approx(envs.piecewise.motor_gain(info["context"]), rel=1e-6)  # info holds float32
        expected, expected_reward, _, _, _ = reference.step(gain * np.asarray(action, dtype=np.float64))
        np.testing.assert_allclose(observation, expected, rtol=1e-6)
        assert reward == pytest.approx(expected_reward)
        signs.add(np.sign(gain))
    assert signs == {-1.0, 1.0}  # the polarity flips within the episode
    assert check_context_env(gym.make("SeCBAD-PendulumGain-v0"), segment_source="context") == []


def test_bad_wrapper_arguments_are_one_line():
    base = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match="context_space: expected a gymnasium.spaces.Box, got Discrete"):
        envs.PiecewiseContextWrapper(base, gym.spaces.Discrete(3), set_mass)
    with pytest.raises(ValueError, match="context_space: expected finite bounds with low < high"):
        envs.PiecewiseContextWrapper(base, gym.spaces.Box(-np.inf, 1.0, (1,)), set_mass)
    with pytest.raises(ValueError, match="apply_context: expected a function"):
        envs.PiecewiseContextWrapper(base, gym.spaces.Box(0.0, 1.0, (1,)), "mass")
    with pytest.raises(ValueError, match="change_threshold: expected a finite float >= 0"):
        envs.PiecewiseContextWrapper(base, gym.spaces.Box(0.0, 1.0, (1,)), set_mass, change_threshold=-1)
    with pytest.raises(gym.error.ResetNeeded):
        pendulum().step(np.zeros(1))


class InfoEnv(gym.Env):
    """A stand-in env whose infos are what ``infos(step)`` returns (step 1: the reset)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def __init__(self, infos, **attributes):
        self.infos, self.t = infos, 1
        for name, value in attributes.items():
            setattr(self, name, value)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 1
        return np.zeros(2, np.float32), self.infos(self.t)

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 0.0, False, self.t >= 40, self.infos(self.t)


def good(t):
    """Segments of 10 steps, contexts 0, 1, 2... with noise below 0.01."""
    start = (t - 1) % 10 == 0
    segment = (t - 1) // 10
    return {
        "context": np.array([segment + 0.001 * np.sin(t)], np.float32),
        "latent_context": np.array([float(segment)], np.float32),
        "segment_start": start,
        "segment_length": (t - 1) % 10 + 1,
    }


PRIOR = {"mean": 2.0, "std": 1.0, "noise_std": 0.01}


def without(key, when=lambda t: True):
    return lambda t: {k: v for k, v in good(t).items() if not (k == key and when(t))}


def changed(key, value, when):
    return lambda t: {**good(t), key: value(t) if callable(value) else value} if when(t) else good(t)


MALFORMED = [
    ("context", InfoEnv(without("context", lambda t: t == 5), context_prior=PRIOR), "info['context']: missing at step 5"),
    (
        "context",
        InfoEnv(changed("context", np.zeros(2, np.float32), lambda t: t == 12), context_prior=PRIOR),
        "info['context']: its shape changed from (1,) to (2,) at step 12",
    ),
    (
        "context",
        InfoEnv(changed("context", np.array([np.nan], np.float32), lambda t: t == 3), context_prior=PRIOR),
        "info['context']: expected finite values, got [nan] at step 3",
    ),
    ("context", InfoEnv(good), "context_prior: segment_source='context' needs the env's context_prior"),
    ("oracle", InfoEnv(lambda t: {}), "info['segment_start']: missing at the reset (segment_source='oracle' reads it"),
    (
        "trajectory",
        InfoEnv(without("segment_start")),
        "info: has ['segment_length', 'latent_context'] but not ['segment_start']",
    ),
    (
        "trajectory",
        InfoEnv(changed("segment_length", lambda t: good(t)["segment_length"] + 1, lambda t: t == 6)),
        "info['segment_length']: expected it to count up from 1 at each segment start, got 7 at step 6 where 6 was due",
    ),
    (
        "trajectory",
        InfoEnv(changed("latent_context", np.array([9.0], np.float32), lambda t: t == 4)),
        "info['latent_context']: changed within a segment at step 4",
    ),
    (
        "trajectory",
        InfoEnv(changed("segment_start", False, lambda t: t == 1)),
        "info['segment_start']: expected True at the reset (step 1 of a segment), got False",
    ),
    (
        "trajectory",
        InfoEnv(changed("context", lambda t: good(t)["latent_context"] + 0.5, lambda t: t == 8), context_prior=PRIOR),
        "info['context']: [0.5] is more than 6 noise stds ([0.01]) from the segment's context [0.0] at step 8",
    ),
    (
        "trajectory",
        InfoEnv(changed("segment_length", 2.5, lambda t: t == 2)),
        "info['segment_length']: expected an int, got 2.5 at step 2",
    ),
    (
        "trajectory",
        InfoEnv(lambda t: good(t) if t < 20 else {}),
        "info: the truth keys ['segment_start', 'segment_length', 'latent_context'] appear at some steps only",
    ),
]


@pytest.mark.parametrize("source, env, message", MALFORMED, ids=[m[2][:40] for m in MALFORMED])
def test_the_checker_catches_each_malformed_env_with_one_line(source, env, message):
    problems = check_context_env(env, segment_source=source, n_steps=100, warn=False)
    assert len(problems) == 1 and problems[0].startswith(message), problems


def test_the_checker_on_good_envs_ours_and_attribute_problems():
    assert check_context_env(InfoEnv(good, context_prior=PRIOR), segment_source="context", warn=False) == []
    for env_id in ("SeCBAD-CheetahDir-v0", "SeCBAD-RTC-v0", "SeCBAD-GridWorld-v0"):
        env = gym.make(env_id)
        assert check_context_env(env, "context", "empirical", "effective", n_steps=250) == [], env_id
    assert check_context_env(pendulum(noise_std=0.05), segment_source="context", hazard="empirical") == []
    problems = check_context_env(InfoEnv(good), hazard="empirical", trajectory_hazard="effective", warn=False)
    assert [line.split(":")[0] for line in problems] == ["process", "process"]
    dict_observations = InfoEnv(good)
    dict_observations.observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1.0, 1.0, (2,))})
    assert check_context_env(dict_observations, warn=False)[0].startswith("observation_space: expected a Box")
    with pytest.warns(UserWarning, match="hazard='env': the env has no segment_spec"):
        check_context_env(InfoEnv(good))
    with pytest.warns(UserWarning, match="writes none of"):
        check_context_env(InfoEnv(lambda t: {}), segment_source="trajectory")
    with pytest.raises(ValueError, match="the env does not give SeCBAD what it reads:\n- info\\['context'\\]: missing"):
        check_context_env_or_raise(InfoEnv(without("context"), context_prior=PRIOR), segment_source="context")
    with pytest.raises(ValueError, match="segment_source: expected one of"):
        check_context_env(InfoEnv(good), segment_source="episode")


def test_secbad_trains_on_a_wrapped_env_with_its_exact_hazard():
    from stable_baselines3.common.env_util import make_vec_env

    def make():
        return pendulum(segment_distribution="clipped_normal", segment_params={"mean": 30, "std": 5, "min_length": 10})

    venv = make_vec_env(make, n_envs=2, seed=0, wrapper_class=envs.PreviousRewardObservation)
    model = SeCBADPPO(
        "SeCBADPolicy", venv, n_steps=32, batch_size=64, latent_dim=2, top_k=8, vae_batch_size=2, n_elbo=8, n_decode=8
    )
    model.learn(512)  # past the first episodes' end (200 steps)
    assert isinstance(model.env.estimator.hazard, ClippedNormalHazard)  # read from the wrapper's segment_spec
    assert model.resolved.context_dim == 1 and len(model.vae_buffer) > 0
    # an env without segment_spec falls back to the constant hazard, with a warning
    plain = make_vec_env(lambda: InfoEnv(good, context_prior=PRIOR), wrapper_class=envs.PreviousRewardObservation)
    with pytest.warns(UserWarning, match="hazard='env': the env has no segment_spec"):
        SeCBADPPO("SeCBADPolicy", plain, n_steps=32, batch_size=32, latent_dim=2, top_k=8).learn(32)


EXAMPLE_RUNS = [
    ("SeCBAD-PendulumMass-v0", algo)
    for algo in ("secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo", "ppo", "oracle_ppo", "recurrent_ppo")
] + [("SeCBAD-PendulumGain-v0", algo) for algo in ("secbad_ppo", "ppo")]


@pytest.mark.parametrize("env_id, algo", EXAMPLE_RUNS)
def test_the_example_env_trains_with_every_algorithms_zoo_entry(tmp_path, cli, env_id, algo):
    """The fast version of the examples' learning checks: each zoo entry of SeCBAD-PendulumMass-v0,
    and the two of SeCBAD-PendulumGain-v0's check, trains (one rollout, two envs) and evaluates; the
    learning check itself is slow-marked (``tests/test_learning_slow.py``)."""
    small = ["-params", "n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:1"]
    if algo in ("secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo"):
        small += ["n_elbo:8", "n_decode:8", "vae_batch_size:2"]
    arguments = ["--algo", algo, "--env", env_id, "-n", "128", "-f", tmp_path, "--eval-freq", "-1"]
    cli.run("train.py", *arguments, *small, cwd=tmp_path)
    model = tmp_path / algo / f"{env_id}_1" / f"{env_id}.zip"
    assert model.is_file()
    output = tmp_path / "evaluation.json"
    evaluation = ["--model", f"{algo}:{model}", "--env", env_id, "--n-episodes", "1", "--json", output]
    cli.run("evaluate.py", *evaluation, cwd=tmp_path)
    (result,) = json.loads(output.read_text())["results"].values()
    assert np.isfinite(result["return_mean"])
    if algo == "secbad_ppo":  # the wrapper writes the truth: detection metrics on effective mass changes
        assert result["n_changes_effective"] >= 1


def test_the_custom_env_example_runs():
    import pathlib
    import subprocess
    import sys

    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "custom_env.py"
    result = subprocess.run(
        [sys.executable, str(script), "--steps", "1024"], capture_output=True, text=True, timeout=300, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert lines[0] == "check_context_env: no problems" and "'name': 'clipped_normal', 'mean': 60.0" in lines[1]
    assert lines[2].startswith("return ") and "detection of effective length changes: F1" in lines[2]
