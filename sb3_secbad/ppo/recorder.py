"""The episodes in progress of a batch of envs, recorded row by row for the VAE and the statistics."""

from typing import Dict, List, Optional, Tuple

import numpy as np

from sb3_secbad.inference.traces import EpisodeTrace

#: rows allocated per env before the first doubling
_INITIAL_CAPACITY = 256


class EpisodeRecorder:
    """Per-env arrays of the episodes in progress; row ``k`` of an env holds its step ``k + 1``.

    Each step appends one row per env (:meth:`append`); the action and reward that leave a row are
    written when the next step arrives (:meth:`complete_last_rows`); :meth:`finish` hands back an
    env's whole episode and starts its next one. Arrays grow by doubling, so the per-step cost does
    not depend on the episode's length. Numpy arrays rather than Python lists of rows: one
    fancy-indexed write per field per step for all envs.

    Fields: ``obs``, ``actions``, ``rewards``, ``contexts`` (``info["context"]``), ``segment_start``,
    ``true_length`` (``info["segment_length"]``, 0 if absent), ``map_length`` (the estimator's G*),
    ``latent_context`` (``info["latent_context"]``) and, when ``posterior_width`` is given, ``posterior``
    (the estimator's p(G_t | .) as a table over lengths 1..width). The posterior is recorded as the
    estimator keeps it, ``C`` slots of (length, probability) per row, and made a dense table only
    when the episode is handed back: writing ``C`` slots per step instead of ``width`` columns.

    :param n_envs: number of envs
    :param obs_dim: size of the state
    :param action_dim: size of the action as the VAE sees it
    :param posterior_width: columns of the recorded posterior (``None``: not recorded); widened by
        :meth:`fit_posterior_width`
    """

    def __init__(self, n_envs: int, obs_dim: int, action_dim: int, posterior_width: Optional[int] = None):
        self.n_envs, self.obs_dim, self.action_dim = n_envs, obs_dim, action_dim
        self.posterior_width = posterior_width
        #: rows recorded so far of each env's episode in progress
        self.steps = np.zeros(n_envs, dtype=np.int64)
        self.arrays: Dict[str, np.ndarray] = {}
        #: the traces of the finished episodes not yet taken (:meth:`pop_traces`)
        self.finished_traces: List[EpisodeTrace] = []
        self._posterior_slots = 0

    @property
    def records_posterior(self) -> bool:
        return self.posterior_width is not None

    def _allocate(self, capacity: int, context_dim: int, latent_dim: int) -> None:
        shapes = {
            "obs": ((self.obs_dim,), np.float32),
            "actions": ((self.action_dim,), np.float32),
            "rewards": ((), np.float32),
            "contexts": ((context_dim,), np.float32),
            "segment_start": ((), bool),
            "true_length": ((), np.int64),
            "map_length": ((), np.int64),
            "latent_context": ((latent_dim,), np.float32),
        }
        if self.records_posterior:
            shapes["posterior_lengths"] = ((self._posterior_slots,), np.int64)
            shapes["posterior_probs"] = ((self._posterior_slots,), np.float32)
        old, self.arrays = self.arrays, {}
        for key, (shape, dtype) in shapes.items():
            self.arrays[key] = np.zeros((self.n_envs, capacity) + shape, dtype)
            if key in old:
                self.arrays[key][:, : old[key].shape[1]] = old[key]

    def fit_posterior_width(self, longest_possible: int) -> int:
        """Widen the posterior table (to twice ``longest_possible``) when a segment may now be
        longer than it is; return the width.

        :param longest_possible: the longest segment length any env's posterior can give now
        """
        if longest_possible > self.posterior_width:
            self.posterior_width = 2 * longest_possible
        return self.posterior_width

    def append(
        self,
        envs: np.ndarray,
        obs: np.ndarray,
        contexts: Optional[np.ndarray],
        segment_start: np.ndarray,
        true_length: np.ndarray,
        map_length: np.ndarray,
        latent_context: np.ndarray,
        posterior: Optional[Tuple[np.ndarray, np.ndarray]] = None,
    ) -> None:
        """Append one row to the episodes of the envs ``envs``; every other argument has one row per
        env of the batch (``n_envs`` rows), of which those of ``envs`` are written.

        :param envs: indices of the envs to append to
        :param obs: ``(n_envs, obs_dim)`` states
        :param contexts: ``(n_envs, context_dim)`` or ``None`` (the env reports no context)
        :param segment_start: ``(n_envs,)`` bool
        :param true_length: ``(n_envs,)`` the true segment lengths (0: unknown)
        :param map_length: ``(n_envs,)`` the estimator's most probable segment length
        :param latent_context: ``(n_envs, latent_dim)`` the env's latent context
        :param posterior: the estimator's posterior (when recorded): its slots' lengths (0: empty
            slot) and probabilities, ``(n_envs, C)`` each; no length above the width
            :meth:`fit_posterior_width` returned
        """
        if not self.arrays:
            if self.records_posterior:
                self._posterior_slots = posterior[0].shape[1]
            self._allocate(_INITIAL_CAPACITY, 0 if contexts is None else contexts.shape[1], latent_context.shape[1])
        rows = self.steps[envs]
        if rows.size and rows.max() >= self.arrays["obs"].shape[1]:
            self._allocate(
                2 * self.arrays["obs"].shape[1], self.arrays["contexts"].shape[-1], self.arrays["latent_context"].shape[-1]
            )
        arrays = self.arrays
        arrays["obs"][envs, rows] = obs[envs]
        if contexts is not None:
            arrays["contexts"][envs, rows] = contexts[envs]
        arrays["segment_start"][envs, rows] = segment_start[envs]
        arrays["true_length"][envs, rows] = true_length[envs]
        arrays["map_length"][envs, rows] = map_length[envs]
        arrays["latent_context"][envs, rows] = latent_context[envs]
        if self.records_posterior:
            arrays["posterior_lengths"][envs, rows] = posterior[0][envs]
            arrays["posterior_probs"][envs, rows] = posterior[1][envs]
        self.steps[envs] += 1

    def complete_last_rows(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        """Write the action taken from, and the reward received after, every env's last row.

        :param actions: ``(n_envs, action_dim)``
        :param rewards: ``(n_envs,)``
        """
        everyone = np.arange(self.n_envs)
        self.arrays["actions"][everyone, self.steps - 1] = actions
        self.arrays["rewards"][everyone, self.steps - 1] = rewards

    def finish(self, env: int) -> Dict[str, np.ndarray]:
        """The recorded episode of ``env`` (copies, one row per step; the last row's action and reward
        are 0: the last state has none), and the start of its next episode. Its trace (the truth and
        the estimator's G*_t) joins :attr:`finished_traces` where the env wrote the truth."""
        steps = int(self.steps[env])
        episode = {key: values[env, :steps].copy() for key, values in self.arrays.items() if not key.startswith("posterior_")}
        episode["actions"][-1], episode["rewards"][-1] = 0.0, 0.0
        if self.records_posterior:
            # column g holds p(G = g); empty slots (length 0) land in column 0, which is dropped
            dense = np.zeros((steps, self.posterior_width + 1), np.float32)
            lengths = self.arrays["posterior_lengths"][env, :steps]
            np.put_along_axis(dense, lengths, self.arrays["posterior_probs"][env, :steps], axis=1)
            episode["posterior"] = dense[:, 1:]
        self.steps[env] = 0
        trace = EpisodeTrace(
            segment_start=episode["segment_start"],
            true_length=episode["true_length"],
            latent_context=episode["latent_context"],
            map_length=episode["map_length"],
            reward=episode["rewards"],
        )
        if trace.has_truth:
            self.finished_traces.append(trace)
        return episode

    def pop_traces(self) -> List[EpisodeTrace]:
        """The traces of the episodes finished since the last call (the detection statistics' data)."""
        traces, self.finished_traces = self.finished_traces, []
        return traces

    def restart(self) -> None:
        """Drop every episode in progress (the envs were reset)."""
        self.steps[:] = 0
