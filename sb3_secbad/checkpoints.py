"""Resumable checkpoints: a training run killed part-way continues where it stopped.

rl-zoo3's ``--save-freq`` keeps model snapshots (``rl_model_<N>_steps.zip``) but not the
``VecNormalize`` statistics that go with them, and ``-i`` on a snapshot starts a new run of the full
budget with the learning-rate schedule from its beginning. :class:`ResumableCheckpointCallback`
writes, at the start of a rollout (after the previous update, so nothing is half done), one folder
that holds all a continuation needs::

    <run folder>/checkpoint/model.zip                  the model (weights, optimisers, step count)
    <run folder>/checkpoint/<env id>/vecnormalize.pkl  the normaliser, where rl-zoo3's -i looks for it
    <run folder>/checkpoint/progress.json              {"num_timesteps": N, "train_seconds": S}

The folder is replaced atomically (written beside it, then renamed), so a kill at any moment leaves
the previous checkpoint or the new one, never a torn one. ``train.py -i <run>/checkpoint/model.zip``
with the run's budget ``-n`` then trains the remaining steps only, with ``reset_num_timesteps=False``
so the step count and the schedules go on from N (see :func:`checkpoint_progress`); S is the
training wall time behind the checkpoint, over every part of the run. What does not
survive a resume: the envs restart their episodes, the random streams are reseeded, and the
rollout data of the belief model's buffer starts empty.
"""

import json
import os
import pathlib
import shutil
import time
from typing import Optional, Union

from stable_baselines3.common.callbacks import BaseCallback

from sb3_secbad.validation import check_positive_int

#: the checkpoint's folder inside a run folder
CHECKPOINT_FOLDER = "checkpoint"
#: the checkpoint's step count, beside its model
PROGRESS_FILE = "progress.json"
#: written by a resumed run into its new run folder: where it started from
RESUMED_FROM_FILE = "resumed_from.json"
#: the model's file name inside the checkpoint folder
MODEL_FILE = "model.zip"


class ResumableCheckpointCallback(BaseCallback):
    """Every ``save_freq`` env steps (counted over all envs), replace ``<save_path>/checkpoint``
    with the model, its ``VecNormalize`` statistics and its step count.

    :param save_freq: env steps between checkpoints (the first is written once that many are done)
    :param save_path: the run folder
    :param env_name: the env id (the normaliser's sub-folder, as rl-zoo3 lays it out)
    :param verbose: 1 logs a line per checkpoint (SB3 logger, level INFO)
    :param train_seconds_before: training wall time of the earlier parts of a run continued from a
        checkpoint (the checkpoints count it in; ``None``: unknown, and then not recorded)
    """

    def __init__(
        self,
        save_freq: int,
        save_path: Union[str, os.PathLike],
        env_name: str,
        verbose: int = 0,
        train_seconds_before: Optional[float] = 0.0,
    ):
        super().__init__(verbose)
        self.save_freq = check_positive_int("save_freq", save_freq)
        self.save_path = pathlib.Path(save_path)
        self.env_name = env_name
        self.train_seconds_before = train_seconds_before
        self._next_save: Optional[int] = None
        self._start = time.perf_counter()

    def _init_callback(self) -> None:
        self._next_save = self.num_timesteps + self.save_freq
        self._start = time.perf_counter()

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next_save:
            self.save()
            self._next_save = self.num_timesteps + self.save_freq

    def _on_step(self) -> bool:
        return True

    def save(self) -> pathlib.Path:
        """Write the checkpoint now; its folder."""
        final = self.save_path / CHECKPOINT_FOLDER
        partial = self.save_path / f"{CHECKPOINT_FOLDER}.partial"
        previous = self.save_path / f"{CHECKPOINT_FOLDER}.previous"
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
        self.model.save(partial / MODEL_FILE)
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            (partial / self.env_name).mkdir()
            vec_normalize.save(str(partial / self.env_name / "vecnormalize.pkl"))
        seconds = None
        if self.train_seconds_before is not None:
            seconds = round(self.train_seconds_before + time.perf_counter() - self._start, 1)
        (partial / PROGRESS_FILE).write_text(json.dumps({"num_timesteps": int(self.num_timesteps), "train_seconds": seconds}))
        # a directory cannot be renamed over a full one: move the old one aside first; a kill in
        # between leaves checkpoint.previous, which find_checkpoint falls back to
        shutil.rmtree(previous, ignore_errors=True)
        if final.exists():
            final.rename(previous)
        partial.rename(final)
        shutil.rmtree(previous, ignore_errors=True)
        if self.verbose >= 1:
            self.logger.info(f"Checkpoint at {self.num_timesteps} steps: {final}")
        return final


def find_checkpoint(run_folder: Union[str, os.PathLike]) -> Optional[pathlib.Path]:
    """The model of the newest complete checkpoint in ``run_folder``, or None."""
    for name in (CHECKPOINT_FOLDER, f"{CHECKPOINT_FOLDER}.previous"):
        model = pathlib.Path(run_folder) / name / MODEL_FILE
        if model.is_file() and (model.parent / PROGRESS_FILE).is_file():
            return model
    return None


def checkpoint_progress(model_path: Union[str, os.PathLike]) -> Optional[int]:
    """The step count of the checkpoint whose model is ``model_path``; None for a model that is not
    a checkpoint (a final model, an rl-zoo3 snapshot): ``-i`` on it trains a new budget as usual."""
    progress = _read_progress(model_path)
    return None if progress is None else int(progress["num_timesteps"])


def checkpoint_train_seconds(model_path: Union[str, os.PathLike]) -> Optional[float]:
    """The training wall time behind the checkpoint whose model is ``model_path`` (all parts of its
    run); None where unknown (not a checkpoint, or one written before the time was recorded)."""
    progress = _read_progress(model_path)
    return None if progress is None else progress.get("train_seconds")


def _read_progress(model_path: Union[str, os.PathLike]) -> Optional[dict]:
    """The ``progress.json`` beside ``model_path``, or None where there is none."""
    progress = pathlib.Path(model_path).parent / PROGRESS_FILE
    return json.loads(progress.read_text()) if progress.is_file() else None
