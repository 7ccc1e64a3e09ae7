"""Per-step traces of episodes: the one schema that the detection metrics read.

Every place that scores change detection (the rollout statistics of ``BeliefVecEnv``,
``TrajectoryDetectionCallback`` during training, ``evaluate.py`` and the benchmarks) builds the same
:class:`EpisodeTrace` from the env's infos with :class:`TraceBuilder`, under the same rule: the
info contract's ``segment_start``, ``segment_length`` and ``latent_context`` are read where the env
writes them, and an env that writes none of them is traced without truth (``has_truth`` False, no
detection metrics); one that writes only some is an error naming the missing keys.
"""

import dataclasses
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np

#: the info keys of the truth a trace records (the SeCBAD info contract)
TRUTH_KEYS = ("segment_start", "segment_length", "latent_context")


@dataclasses.dataclass
class EpisodeTrace:
    """One episode, row ``t`` for step ``t + 1`` (row 0: the reset's observation).

    :param segment_start: ``(T,)`` bool, ``info["segment_start"]``
    :param true_length: ``(T,)`` int, ``info["segment_length"]`` (the true G_t; 0: unknown)
    :param latent_context: ``(T, d)`` float, ``info["latent_context"]`` (the context the change
        spec's effective changes are measured on; NaN where unknown)
    :param map_length: ``(T,)`` int, the estimator's G*_t at each row (empty: no estimator)
    :param reward: ``(T,)`` the reward received after the row's action
    :param extras: other per-step arrays by name (posteriors, beliefs, the bound's quantities...)
    """

    segment_start: np.ndarray
    true_length: np.ndarray
    latent_context: np.ndarray
    map_length: np.ndarray
    reward: np.ndarray
    extras: Dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.segment_start.shape[0])

    @property
    def has_truth(self) -> bool:
        """Whether every row has a known true segment length (what the detection metrics need)."""
        return self.length > 0 and bool((self.true_length > 0).all())

    def with_map_length(self, map_length: np.ndarray) -> "EpisodeTrace":
        """The same episode scored with another G*_t (a held MAP, the bound's)."""
        map_length = np.asarray(map_length)
        if map_length.shape != self.segment_start.shape:
            raise ValueError(f"map_length: expected shape {self.segment_start.shape}, got {map_length.shape}")
        return dataclasses.replace(self, map_length=map_length)


def truth_of(info: Mapping[str, Any]) -> Optional[tuple]:
    """``(segment_start, segment_length, latent_context)`` of one step's info, ``None`` where the
    env writes none of the :data:`TRUTH_KEYS`; an error where it writes only some."""
    present = [key for key in TRUTH_KEYS if key in info]
    if not present:
        return None
    if len(present) < len(TRUTH_KEYS):
        missing = [key for key in TRUTH_KEYS if key not in info]
        raise ValueError(f"info: expected all of {list(TRUTH_KEYS)} (the SeCBAD info contract), got none of {missing}")
    latent = np.asarray(info["latent_context"], dtype=np.float64).reshape(-1)
    return bool(info["segment_start"]), int(info["segment_length"]), latent


class TraceBuilder:
    """Builds one :class:`EpisodeTrace` step by step: :meth:`add_step` with the info of the
    observation the agent acts on (and the estimator's G*_t), then :meth:`add_reward` with what the
    action earned, and :meth:`finish` at the episode's end.

    :param extras: names of per-step extras the trace has even where no value was recorded (an
        empty array then)
    """

    def __init__(self, extras: Sequence[str] = ()) -> None:
        self.segment_start: List[bool] = []
        self.true_length: List[int] = []
        self.latent_context: List[np.ndarray] = []
        self.map_length: List[int] = []
        self.reward: List[float] = []
        self.extras: Dict[str, list] = {key: [] for key in extras}

    def add_step(self, info: Mapping[str, Any], map_length: Optional[int] = None, **extras: Any) -> None:
        """Record the truth of the observation's info, the estimator's G*_t and any extra values.

        :param info: the info that came with the observation (the reset info for row 0)
        :param map_length: the estimator's G*_t after absorbing this observation (``None``: no estimator)
        :param extras: further per-step values by name
        """
        truth = truth_of(info)
        start, length, latent = (False, 0, np.full(1, np.nan)) if truth is None else truth
        self.segment_start.append(start)
        self.true_length.append(length)
        self.latent_context.append(latent)
        if map_length is not None:
            self.map_length.append(int(map_length))
        for key, value in extras.items():
            self.extras.setdefault(key, []).append(value)

    def add_reward(self, reward: float) -> None:
        self.reward.append(float(reward))

    def add_extra(self, key: str, value: Any) -> None:
        """Append a per-step value recorded apart from :meth:`add_step` (after the env's step)."""
        self.extras.setdefault(key, []).append(value)

    def finish(self) -> EpisodeTrace:
        return EpisodeTrace(
            segment_start=np.asarray(self.segment_start, dtype=bool),
            true_length=np.asarray(self.true_length, dtype=np.int64),
            latent_context=np.stack(self.latent_context) if self.latent_context else np.zeros((0, 1)),
            map_length=np.asarray(self.map_length, dtype=np.int64),
            reward=np.asarray(self.reward, dtype=np.float64),
            extras={key: np.asarray(values) for key, values in self.extras.items()},
        )
