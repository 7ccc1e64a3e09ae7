"""Maze navigation to piecewise-stable goals on gymnasium-robotics (SeCBAD-PointMaze-v0, SeCBAD-AntMaze-v0).

The hidden context is the goal: an empty cell's centre (x, y), redrawn uniformly among the maze's
goal cells at every segment start (the segment process of :mod:`envs.segments`), without resetting
the agent. The per-step context is ``x_t = goal + N(0, noise_std^2)`` per axis and the dense reward is

    r = -|| (x, y)_agent - x_t ||

(the base env's sparse reward is not used). The observation is the agent's own state only, the
desired goal removed: PointMaze ``(x, y, v_x, v_y)``; AntMaze the torso's ``(x, y)`` followed by the
27 values of the ant's own observation (29 in all). Episodes are never terminated by reaching a goal
(``continuing_task=True``, ``reset_target=False``); they end at the time limit (200 steps).

Intended hyperparameters: those of the MuJoCo tasks in ``zoo_configs`` (the entries for these ids).
"""

import math
from typing import Any, Dict, List, Optional, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium_robotics.envs.maze.ant_maze_v5 import AntMazeEnv
from gymnasium_robotics.envs.maze.maps import U_MAZE
from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

from envs.segments import SegmentProcess

MazeMap = List[List[Union[str, int]]]


class _MazeSegmentEnv(gym.Env):
    """A gymnasium-robotics maze whose goal is piecewise stable and hidden."""

    base_class: type
    metadata = {"render_modes": ["rgb_array", "depth_array", "human"], "render_fps": 50}
    #: a change counts when the goal moves to another cell (``sb3_secbad.inference.effective_segmentation``)
    change_spec = {"threshold": 0.0, "period": None}

    def __init__(
        self,
        maze_map: MazeMap = U_MAZE,
        noise_std: float = 0.1,
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        render_mode: Optional[str] = None,
        **maze_kwargs: Any,
    ):
        for fixed in ("continuing_task", "reset_target", "reward_type"):
            if fixed in maze_kwargs:
                raise ValueError(
                    f"{type(self).__name__}: '{fixed}' is fixed by the task (goals change by segment), "
                    f"got {maze_kwargs[fixed]!r}"
                )
        self.maze_env = self.base_class(
            maze_map=maze_map, render_mode=render_mode, continuing_task=True, reset_target=False, **maze_kwargs
        )
        self.render_mode = render_mode
        self.goal_locations = np.array(self.maze_env.maze.unique_goal_locations, dtype=np.float64)
        if len(self.goal_locations) < 2:
            raise ValueError(f"maze_map: expected at least 2 goal cells, got {len(self.goal_locations)}")
        count = len(self.goal_locations)
        self.process = SegmentProcess(
            lambda rng: self.goal_locations[rng.integers(count)], noise_std, segment_distribution, segment_params
        )
        low, high = self.goal_locations.min(axis=0), self.goal_locations.max(axis=0)
        self.latent_context_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.context_prior = {
            "mean": self.goal_locations.mean(axis=0),
            "std": np.maximum(self.goal_locations.std(axis=0), 0.5),
            "noise_std": self.process.noise_std,
        }
        size = self._state(self.maze_env.observation_space.sample()).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float64)
        self.action_space = self.maze_env.action_space

    @property
    def segment_spec(self) -> Dict[str, Any]:
        """Segment-length distribution, for ``sb3_secbad.inference.hazard_from_spec``."""
        return self.process.segment_spec

    def _state(self, observation: Dict[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def _set_goal(self) -> None:
        self.maze_env.goal = self.process.latent_context.copy()
        self.maze_env.update_target_site_pos()

    def _distance(self, position: np.ndarray, target: np.ndarray) -> float:
        # math.hypot: np.linalg.norm costs ~2 us, a tenth of a PointMaze step
        return math.hypot(position[0] - target[0], position[1] - target[1])

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        observation, info = self.maze_env.reset(seed=seed, options=options)
        self.process.reset(self.np_random)
        self._set_goal()
        return self._state(observation), self.process.write_info({"success": False})

    def step(self, action):
        observation, _, _, truncated, info = self.maze_env.step(action)
        self.process.advance(self.np_random)
        if self.process.segment_start:
            self._set_goal()
        position = observation["achieved_goal"]
        reward = -self._distance(position, self.process.context)
        info["success"] = self._distance(position, self.process.latent_context) <= 0.45
        info["position"] = position.copy()
        return self._state(observation), reward, False, bool(truncated), self.process.write_info(info)

    def render(self):
        return self.maze_env.render()

    def close(self):
        self.maze_env.close()

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the agent's x position (the goal's first coordinate).

        :param info: the info of the step that led to the current state
        """
        return float(info["position"][0])


class PointMazeSegmentEnv(_MazeSegmentEnv):
    """SeCBAD-PointMaze-v0: a point mass in PointMaze (U-maze by default) chasing a hidden goal that
    moves between segments. Observation ``(x, y, v_x, v_y)``.

    :param maze_map: the maze (gymnasium-robotics format; ``1`` walls, ``0`` free cells)
    :param noise_std: per-step noise on the reported goal ``info["context"]`` (used by the reward)
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    :param render_mode: passed to the maze
    :param maze_kwargs: other PointMaze arguments
    """

    base_class = PointMazeEnv

    def _state(self, observation: Dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(observation["observation"], dtype=np.float64)


class AntMazeSegmentEnv(_MazeSegmentEnv):
    """SeCBAD-AntMaze-v0: the same with AntMaze's ant. Observation: the torso's ``(x, y)`` then the
    ant's 27-value observation (contact forces excluded, as in the Ant tasks; pass
    ``include_cfrc_ext_in_observation=True`` for them).

    :param maze_map: the maze (gymnasium-robotics format; ``1`` walls, ``0`` free cells)
    :param noise_std: per-step noise on the reported goal ``info["context"]`` (used by the reward)
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    :param render_mode: passed to the maze
    :param maze_kwargs: other AntMaze arguments
    """

    base_class = AntMazeEnv

    def __init__(self, *args, include_cfrc_ext_in_observation: bool = False, **kwargs):
        super().__init__(*args, include_cfrc_ext_in_observation=include_cfrc_ext_in_observation, **kwargs)

    def _state(self, observation: Dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([observation["achieved_goal"], observation["observation"]]).astype(np.float64)
