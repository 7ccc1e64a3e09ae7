"""Gymnasium environments with piecewise-stable hidden context; ``import envs`` registers them.

| id | task |
|---|---|
| ``SeCBAD-AntDir-v0`` | Ant runs in a direction that changes between segments |
| ``SeCBAD-AntVel-v0`` | Ant reaches a planar target velocity |
| ``SeCBAD-CheetahDir-v0`` | HalfCheetah runs forward or backward |
| ``SeCBAD-CheetahVel-v0`` | HalfCheetah matches a target velocity |
| ``SeCBAD-CheetahGoal-v0`` | HalfCheetah reaches a goal position |
| ``SeCBAD-GridWorld-v0`` | the paper's grid world with a hidden, moving goal |
| ``SeCBAD-PointMaze-v0`` | a point mass in a U-maze chasing a hidden goal that moves |
| ``SeCBAD-AntMaze-v0`` | the same with AntMaze's ant |
| ``SeCBAD-RTC-v0`` | a video sender picks its bitrate over a link with hidden capacity and RTT |
| ``SeCBAD-PendulumMass-v0`` | gymnasium's Pendulum with a mass that jumps (``PiecewiseContextWrapper``'s example) |
| ``SeCBAD-PendulumGain-v0`` | the same with a motor whose polarity and strength jump (the right torque flips) |

Every id takes ``max_episode_steps`` (default 200) and the context-process keyword arguments of
:mod:`envs.segments` through ``gymnasium.make``.
"""

import importlib
from typing import Any

from gymnasium.envs.registration import register, registry

from envs.gridworld import GridWorldEnv
from envs.mujoco_tasks import AntDirEnv, AntVelEnv, CheetahDirEnv, CheetahGoalEnv, CheetahVelEnv
from envs.piecewise import PiecewiseContextWrapper
from envs.rtc import RTCEnv
from envs.segments import SEGMENT_DEFAULTS, SegmentProcess
from envs.wrappers import OracleContextObservation, PreviousRewardObservation, StepVelocityObservation

#: registered id -> entry point
ENV_IDS = {
    "SeCBAD-AntDir-v0": "envs.mujoco_tasks:AntDirEnv",
    "SeCBAD-AntVel-v0": "envs.mujoco_tasks:AntVelEnv",
    "SeCBAD-CheetahDir-v0": "envs.mujoco_tasks:CheetahDirEnv",
    "SeCBAD-CheetahVel-v0": "envs.mujoco_tasks:CheetahVelEnv",
    "SeCBAD-CheetahGoal-v0": "envs.mujoco_tasks:CheetahGoalEnv",
    "SeCBAD-GridWorld-v0": "envs.gridworld:GridWorldEnv",
    "SeCBAD-PointMaze-v0": "envs.mazes:PointMazeSegmentEnv",
    "SeCBAD-AntMaze-v0": "envs.mazes:AntMazeSegmentEnv",
    "SeCBAD-RTC-v0": "envs.rtc.env:RTCEnv",
    "SeCBAD-PendulumMass-v0": "envs.piecewise:pendulum_mass",
    "SeCBAD-PendulumGain-v0": "envs.piecewise:pendulum_gain",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=200)

#: ids whose env declares the reward-likelihood contract of :mod:`envs.likelihood` (the detection
#: bound of ``evaluate.py --detection-bound``)
REWARD_LIKELIHOOD_IDS = tuple(
    env_id
    for env_id, env_class in (
        ("SeCBAD-AntDir-v0", AntDirEnv),
        ("SeCBAD-AntVel-v0", AntVelEnv),
        ("SeCBAD-CheetahDir-v0", CheetahDirEnv),
        ("SeCBAD-CheetahVel-v0", CheetahVelEnv),
        ("SeCBAD-CheetahGoal-v0", CheetahGoalEnv),
        ("SeCBAD-RTC-v0", RTCEnv),
    )
    if env_class.declares_reward_likelihood
)

#: classes imported on first access: the mazes import gymnasium-robotics (and its notice), which only
#: maze users need
_LAZY = {"AntMazeSegmentEnv": "envs.mazes", "PointMazeSegmentEnv": "envs.mazes"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


__all__ = [
    "ENV_IDS",
    "REWARD_LIKELIHOOD_IDS",
    "SEGMENT_DEFAULTS",
    "AntDirEnv",
    "AntMazeSegmentEnv",
    "AntVelEnv",
    "CheetahDirEnv",
    "PiecewiseContextWrapper",
    "CheetahGoalEnv",
    "CheetahVelEnv",
    "GridWorldEnv",
    "OracleContextObservation",
    "PointMazeSegmentEnv",
    "PreviousRewardObservation",
    "StepVelocityObservation",
    "RTCEnv",
    "SegmentProcess",
]
