"""SeCBAD on an env of your own, in three steps: wrap, check, train (docs/custom_envs.md).

The env here is gymnasium's CartPole whose pole length jumps between segments (nothing of it is
registered by this project): ``envs.PiecewiseContextWrapper`` draws the segments and applies each
length, ``sb3_secbad.check_context_env`` reports what SeCBAD could not read, and ``SeCBADPPO`` trains
on it with the segment-length prior read from the wrapper. Then the trajectory posterior's detection
of the length changes is measured on held-out episodes, as ``evaluate.py`` measures it.

Usage: ``python examples/custom_env.py [--steps 20000] [--seed 0]`` (about a minute at the default
on one core; a model that balances takes far more steps: this shows the path, not a result).
"""

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_secbad import SeCBADPPO, check_context_env_or_raise
from sb3_secbad.inference import TraceBuilder, detection_summary


def set_pole_length(env: gym.Env, context: np.ndarray) -> None:
    """CartPole's pole half-length and the quantity its dynamics derive from it."""
    env.length = float(context[0])
    env.polemass_length = env.masspole * env.length


def make_env() -> gym.Env:
    """Step 1, wrap: the pole's half-length in [0.25, 1.0] (CartPole's own is 0.5), segments of
    about 60 steps, a change of 0.1 or more counted as an effective change."""
    return envs.PiecewiseContextWrapper(
        gym.make("CartPole-v1", max_episode_steps=200),
        gym.spaces.Box(0.25, 1.0, (1,)),
        set_pole_length,
        segment_params={"mean": 60, "std": 15, "min_length": 20},
        change_threshold=0.1,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="training env steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    # step 2, check: one line per problem, for the segment source the training uses
    check_context_env_or_raise(make_env(), segment_source="context")
    print("check_context_env: no problems")

    # step 3, train: the training env as every SeCBAD env is (the previous reward in the observation)
    venv = make_vec_env(make_env, n_envs=4, seed=args.seed, wrapper_class=envs.PreviousRewardObservation)
    model = SeCBADPPO("SeCBADPolicy", venv, n_steps=256, batch_size=256, decode_state=True, seed=args.seed, verbose=0)
    model.learn(args.steps)
    print(f"trained {args.steps} steps; segment-length prior read from the wrapper: {model.resolved.segment_hazard}")

    # the trajectory posterior of predict, on 5 held-out episodes (seeds 100-104)
    env = envs.PreviousRewardObservation(make_env())
    traces, returns = [], []
    for episode in range(5):
        obs, info = env.reset(seed=100 + episode)
        trace, state, start, done = TraceBuilder(), None, True, False
        while not done:
            action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
            trace.add_step(info, int(state.estimator.map_length()[0]))
            obs, reward, terminated, truncated, info = env.step(action.item() if np.ndim(action) else action)
            trace.add_reward(reward)
            start, done = False, terminated or truncated
        traces.append(trace.finish())
        returns.append(traces[-1].reward.sum())
    summary = detection_summary(traces, change_spec=env.get_wrapper_attr("change_spec"))
    print(
        f"return {np.mean(returns):.1f}; detection of effective length changes: F1 {summary['f1_effective']:.2f} "
        f"({summary['n_changes_effective']:.0f} changes), G*_t accuracy {summary['map_accuracy_effective']:.2f}"
    )


if __name__ == "__main__":
    main()
