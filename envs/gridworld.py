"""SeCBAD-GridWorld-v0, the paper's motivating example (§4.1).

A ``4 x 5`` grid with one hidden goal cell ``s*`` that is piecewise stable (the segment process of
:mod:`envs.segments`). Actions: 0 up, 1 down, 2 left, 3 right, 4 stay (moves into a wall stay put).
Arriving at cell ``s_t``, the agent receives ``r ~ Bernoulli(p0)`` if ``s_t`` is the goal of step ``t``
and ``r ~ Bernoulli(p1)`` elsewhere, ``p0 > p1``. The observation is the agent's ``(row, col)``.

The exact Bayesian belief over the goal needs only :meth:`GridWorldEnv.goal_log_likelihood`,
``log p(r | agent at s, goal = k)`` for every candidate goal ``k``; the belief itself is computed by
``sb3_secbad.inference.categorical_segment_posterior`` (segment-aware, the joint posterior over
``G_t`` and the goal) and ``sb3_secbad.inference.episode_belief`` (the "vanilla" belief with one
goal per episode). The recursion has one home, the library's inference core; the environment only
states its observation model, so ``envs`` stays free of the library and usable on its own.
"""

import inspect
from typing import Any, Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.segments import SegmentProcess

#: (row, col) change of each action
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [0, 0]])


class GridWorldEnv(gym.Env):
    """Grid world with a piecewise-stable hidden goal.

    :param shape: ``(rows, cols)`` of the grid
    :param p0: reward probability on the goal
    :param p1: reward probability elsewhere (``0 <= p1 < p0 <= 1``)
    :param start_cell: the agent's cell at reset; ``None``: uniform over the grid
    :param goal_cells: cells the goal is drawn from (uniformly); ``None``: every cell
    :param noise_std: per-step noise on the reported goal coordinates ``info["context"]``
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    :param render_mode: ``"ansi"`` renders the grid as text, ``"rgb_array"`` as an image (agent
        blue, goal green, both: cyan)
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}
    #: a change counts when the goal moves to another cell (``sb3_secbad.inference.effective_segmentation``)
    change_spec = {"threshold": 0.0, "period": None}

    def __init__(
        self,
        shape: Tuple[int, int] = (4, 5),
        p0: float = 0.9,
        p1: float = 0.1,
        start_cell: Optional[Tuple[int, int]] = (0, 0),
        goal_cells: Optional[Sequence[Tuple[int, int]]] = None,
        noise_std: float = 0.0,
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        render_mode: Optional[str] = None,
        **unknown: Any,
    ):
        if unknown:
            allowed = sorted(inspect.signature(GridWorldEnv.__init__).parameters.keys() - {"self", "unknown"})
            raise ValueError(f"GridWorldEnv: unknown keyword arguments {sorted(unknown)}; allowed: {allowed}")
        rows, cols = self._check_shape(shape)
        self.shape = (rows, cols)
        if not (0.0 <= float(p1) < float(p0) <= 1.0):
            raise ValueError(f"p0, p1: expected 0 <= p1 < p0 <= 1, got p0={p0!r}, p1={p1!r}")
        self.p0, self.p1 = float(p0), float(p1)
        self.start_cell = None if start_cell is None else self._check_cell("start_cell", start_cell)
        if goal_cells is None:
            goal_cells = [(r, c) for r in range(rows) for c in range(cols)]
        if len(goal_cells) == 0:
            raise ValueError("goal_cells: expected at least one cell, got an empty sequence")
        self.goal_cells = np.array([self._check_cell("goal_cells", cell) for cell in goal_cells], dtype=np.int64)
        if render_mode not in (None, "ansi", "rgb_array"):
            raise ValueError(f"render_mode: expected one of [None, 'ansi', 'rgb_array'], got {render_mode!r}")
        self.render_mode = render_mode
        goal_count = len(self.goal_cells)
        self.process = SegmentProcess(
            lambda rng: self.goal_cells[rng.integers(goal_count)], noise_std, segment_distribution, segment_params
        )
        high = np.array([rows - 1, cols - 1], dtype=np.float32)
        self.observation_space = spaces.Box(np.zeros(2, np.float32), high, dtype=np.float32)
        self.action_space = spaces.Discrete(len(MOVES))
        self.latent_context_space = spaces.Box(np.zeros(2, np.float32), high, dtype=np.float32)
        # a Gaussian description of the goal prior, for the conjugate context model
        self.context_prior = {
            "mean": self.goal_cells.mean(axis=0).astype(np.float64),
            "std": np.maximum(self.goal_cells.std(axis=0), 0.5),
            "noise_std": self.process.noise_std,
        }
        self._cell = np.zeros(2, dtype=np.int64)

    def _check_shape(self, shape) -> Tuple[int, int]:
        try:
            rows, cols = (int(v) for v in shape)
        except (TypeError, ValueError) as error:
            raise ValueError(f"shape: expected (rows, cols), got {shape!r}") from error
        if rows < 1 or cols < 1 or rows * cols < 2:
            raise ValueError(f"shape: expected at least 2 cells, rows and cols >= 1, got {shape!r}")
        return rows, cols

    def _check_cell(self, name: str, cell) -> Tuple[int, int]:
        rows, cols = self.shape
        try:
            row, col = (int(v) for v in cell)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name}: expected (row, col) cells, got {cell!r}") from error
        if not (0 <= row < rows and 0 <= col < cols):
            raise ValueError(f"{name}: expected cells with 0 <= row < {rows} and 0 <= col < {cols}, got {cell!r}")
        return row, col

    @property
    def segment_spec(self) -> Dict[str, Any]:
        """Segment-length distribution, for ``sb3_secbad.inference.hazard_from_spec``."""
        return self.process.segment_spec

    @property
    def goal(self) -> np.ndarray:
        """The current goal cell ``(row, col)``."""
        return self.process.latent_context.astype(np.int64)

    def goal_index(self) -> int:
        """Index of the current goal in :attr:`goal_cells`."""
        return int(np.flatnonzero((self.goal_cells == self.goal).all(axis=1))[0])

    def goal_log_likelihood(self, cell: Sequence[int], reward: float) -> np.ndarray:
        """``log p(reward | agent at cell, goal = k)`` for every ``k`` in :attr:`goal_cells`.

        :param cell: the agent's ``(row, col)`` when the reward was received
        :param reward: 0 or 1
        :return: float64 array ``(len(goal_cells),)``
        """
        on_goal = (self.goal_cells == np.asarray(cell, dtype=np.int64)).all(axis=1)
        probability = np.where(on_goal, self.p0, self.p1)
        with np.errstate(divide="ignore"):
            return np.log(probability if reward > 0.5 else 1.0 - probability)

    def _observation(self) -> np.ndarray:
        return self._cell.astype(np.float32)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if self.start_cell is None:
            self._cell = np.array([self.np_random.integers(self.shape[0]), self.np_random.integers(self.shape[1])])
        else:
            self._cell = np.array(self.start_cell, dtype=np.int64)
        self.process.reset(self.np_random)
        return self._observation(), self.process.write_info({"goal_index": self.goal_index()})

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action: expected an integer in [0, {len(MOVES) - 1}], got {action!r}")
        self._cell = np.clip(self._cell + MOVES[int(action)], 0, np.array(self.shape) - 1)
        self.process.advance(self.np_random)
        on_goal = bool((self._cell == self.goal).all())
        reward = float(self.np_random.random() < (self.p0 if on_goal else self.p1))
        info = self.process.write_info({"goal_index": self.goal_index(), "on_goal": on_goal})
        return self._observation(), reward, False, False, info

    def render(self):
        if self.render_mode == "rgb_array":
            cell = 24
            image = np.full((self.shape[0] * cell, self.shape[1] * cell, 3), 235, dtype=np.uint8)
            image[::cell], image[:, ::cell] = 160, 160
            for (row, col), color in ((tuple(self.goal), (60, 180, 75)), (tuple(self._cell), (40, 90, 220))):
                patch = image[row * cell + 3 : (row + 1) * cell - 2, col * cell + 3 : (col + 1) * cell - 2]
                patch[:] = np.maximum(patch, color) if (row, col) == tuple(self.goal) == tuple(self._cell) else color
            return image
        if self.render_mode != "ansi":
            return None
        rows, cols = self.shape
        lines = []
        for row in range(rows):
            cells = []
            for col in range(cols):
                here = (row, col) == tuple(self._cell)
                goal = (row, col) == tuple(self.goal)
                cells.append("A" if here and not goal else "*" if here else "G" if goal else ".")
            lines.append(" ".join(cells))
        return "\n".join(lines)

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the agent's cell, numbered like ``goal_index``.

        :param info: the info of the step that led to the current state
        """
        return float(self._cell[0] * self.shape[1] + self._cell[1])


def sweep_actions(shape: Tuple[int, int]) -> List[int]:
    """Actions of a path from (0, 0) that visits every cell row by row and returns to (0, 0)."""
    rows, cols = shape
    right, left, down, up = 3, 2, 1, 0
    actions = []
    for row in range(rows):
        actions += [right if row % 2 == 0 else left] * (cols - 1)
        if row < rows - 1:
            actions.append(down)
    actions += [up] * (rows - 1) + ([left] * (cols - 1) if rows % 2 == 1 else [])
    return actions


def walk_fixed_path(seed: int, n_steps: int, **env_kwargs):
    """Walk :func:`sweep_actions` for ``n_steps`` steps (the paper's "same path" comparison).

    :param seed: reset seed
    :param n_steps: number of steps, the reset step included
    :param env_kwargs: arguments of :class:`GridWorldEnv`
    :return: the env, the goal index per step ``(T,)``, the log likelihood table ``(T, K)``
        (row 0, the reset step, is flat: no reward yet) and the true ``G_t`` per step ``(T,)``
    """
    env = GridWorldEnv(**env_kwargs)
    _, info = env.reset(seed=seed)
    path = sweep_actions(env.shape)
    goals, lengths = [info["goal_index"]], [info["segment_length"]]
    # step 1 carries no reward: a flat likelihood
    log_likelihood = [np.zeros(len(env.goal_cells))]
    for t in range(n_steps - 1):
        observation, reward, _, _, info = env.step(path[t % len(path)])
        log_likelihood.append(env.goal_log_likelihood(observation.astype(int), reward))
        goals.append(info["goal_index"])
        lengths.append(info["segment_length"])
    return env, np.array(goals), np.array(log_likelihood), np.array(lengths)
