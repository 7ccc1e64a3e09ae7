"""Running a grid on Ray: one task per run (one CPU, torch at one thread), summaries written by the driver.

Each task trains through ``train.py`` and evaluates through ``evaluate.py`` (subprocesses of the
checkout's own scripts, so a grid run is exactly the command a user would type, and a crash of one
run cannot take its worker down), then returns the run's summary. The driver writes each summary
as it arrives (atomically), skips runs whose summary exists, reports a failed run with its
traceback and goes on with the others.

Ray is the engine: ``ray.init()`` starts a local instance on all the machine's cores by default;
with ``address`` the driver joins a running cluster (``ray start --head`` on one machine,
``ray start --address HEAD:6379`` on the others, each with this checkout at the same path and the
package installed). Summaries come back to the driver through Ray; models stay on the machine that
trained them.
"""

import dataclasses
import json
import os
import pathlib
import platform
import subprocess
import sys
import time
import traceback
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sb3_secbad.checkpoints import RESUMED_FROM_FILE, find_checkpoint
from sb3_secbad.experiments.grid import RunSpec
from sb3_secbad.provenance import SOURCE_ROOT, code_commit, is_clean, train_commits

#: episodes of each of rl-zoo3's periodic evaluations (the learning curve's points)
CURVE_EPISODES = 5
#: lines of a failed script's output kept in the error
_ERROR_TAIL_LINES = 40


def find_checkout(start: Optional[pathlib.Path] = None) -> pathlib.Path:
    """The folder a grid's relative paths (results, logs) start from: ``start`` (default: the
    working directory), resolved. The code the runs execute is the package's (its modules, not the
    files of a checkout), so this need not be one."""
    start = pathlib.Path.cwd() if start is None else pathlib.Path(start)
    if not start.is_dir():
        raise ValueError(f"checkout: expected a folder for the grid's relative paths, got {str(start)!r}")
    return start.resolve()


def _zoo_values(values: Dict[str, Any]) -> List[str]:
    """``key:value`` arguments of rl-zoo3's ``--env-kwargs`` / ``-params``: a string is a Python
    expression already (rl-zoo3 evaluates it), anything else is written as its ``repr``."""
    return [f"{key}:{value if isinstance(value, str) else repr(value)}" for key, value in values.items()]


def train_arguments(spec: RunSpec, folder: pathlib.Path, checkpoint: Optional[pathlib.Path] = None) -> List[str]:
    """The ``train.py`` arguments of a run; with ``checkpoint``, those that continue it from there."""
    arguments = ["--algo", spec.algo, "--env", spec.env_id, "--seed", str(spec.seed), "-f", str(folder)]
    arguments += ["--num-threads", "1", "--eval-freq", str(spec.eval_freq), "--eval-episodes", str(CURVE_EPISODES)]
    arguments += ["--checkpoint-freq", str(spec.checkpoint_freq)]
    if checkpoint is not None:
        arguments += ["-i", str(checkpoint)]
    if spec.n_timesteps is not None:
        arguments += ["-n", str(spec.n_timesteps)]
    if spec.env_kwargs:
        arguments += ["--env-kwargs", *_zoo_values(spec.env_kwargs)]
    if spec.hyperparams:
        arguments += ["-params", *_zoo_values(spec.hyperparams)]
    return arguments


def evaluate_arguments(spec: RunSpec, folder: pathlib.Path, output: pathlib.Path) -> List[str]:
    """The ``evaluate.py`` arguments of a run's held-out evaluation (deterministic actions)."""
    arguments = ["-f", str(folder), "--algo", spec.algo, "--env", spec.env_id, "--n-episodes", str(spec.eval_episodes)]
    arguments += ["--seed", str(spec.eval_seed), "--deterministic", "--json", str(output)]
    if spec.eval_env_kwargs:
        arguments += ["--env-kwargs", *_zoo_values(spec.eval_env_kwargs)]
    if spec.eval_load_kwargs:
        arguments += ["--load-kwargs", *_zoo_values(spec.eval_load_kwargs)]
    return arguments


#: the command modules of the package a run executes
TRAIN_MODULE, EVALUATE_MODULE = "sb3_secbad.cli.train", "sb3_secbad.cli.evaluate"


def _die_with_parent() -> None:
    """Run in the child before it starts: on Linux, have the kernel kill it when the process that
    started it dies (a Ray worker lost with its node), so that no orphaned training goes on writing
    into the run's folder while the grid, resumed, runs it again; elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG


def _run_module(root: pathlib.Path, module: str, arguments: List[str], log: pathlib.Path, append: bool = False) -> float:
    """Run one of the package's commands (``python -m module``) at one thread in ``root``, its output
    to ``log`` (after what it holds, with ``append``); the wall time in seconds. The package is the
    one this process imports (a Ray worker's: the installed package, or Ray's ``runtime_env``)."""
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.perf_counter()
    with open(log, "a" if append else "w") as output:
        output.write(f"$ python -m {module} {' '.join(arguments)}\n")
        output.flush()
        process = subprocess.run(
            [sys.executable, "-m", module, *arguments],
            cwd=root,
            stdout=output,
            stderr=subprocess.STDOUT,
            env=environment,
            preexec_fn=_die_with_parent,
        )
    if process.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-_ERROR_TAIL_LINES:])
        raise RuntimeError(f"{module} exited with status {process.returncode} (log: {log}):\n{tail}")
    return time.perf_counter() - start


def run_parts(run_folder: pathlib.Path) -> List[Tuple[pathlib.Path, Optional[int]]]:
    """The rl-zoo3 run folders a run was trained in, first to last, each with the step count up to
    which it counts (the checkpoint the next part continued from; None for the last part). A run
    never continued from a checkpoint has one part."""
    parts: List[Tuple[pathlib.Path, Optional[int]]] = []
    until = None
    while run_folder is not None:
        parts.insert(0, (run_folder, until))
        resumed_path = run_folder / RESUMED_FROM_FILE
        resumed = json.loads(resumed_path.read_text()) if resumed_path.is_file() else None
        previous = pathlib.Path(resumed["checkpoint"]).parent.parent if resumed else None
        run_folder = previous if previous is not None and previous.is_dir() else None  # moved away: curve from here
        until = resumed["num_timesteps"] if resumed else None
    return parts


def _total_train_seconds(run_folder: pathlib.Path, last_part_seconds: Optional[float]) -> Optional[float]:
    """The training wall time of a run: ``last_part_seconds`` plus the time behind the checkpoint
    the last part continued from (recorded in its ``resumed_from.json``)."""
    if last_part_seconds is None:
        return None
    resumed_path = run_folder / RESUMED_FROM_FILE
    if not resumed_path.is_file():
        return last_part_seconds
    before = json.loads(resumed_path.read_text()).get("train_seconds")
    return None if before is None else round(before + last_part_seconds, 1)


def _learning_curve(run_folder: pathlib.Path) -> Dict[str, List[float]]:
    """rl-zoo3's periodic evaluations of a run (``evaluations.npz``): steps and mean return; for a
    run continued from checkpoints, each part's evaluations up to the checkpoint the next continued from."""
    timesteps: List[int] = []
    returns: List[float] = []
    for part, until in run_parts(run_folder):
        path = part / "evaluations.npz"
        if path.is_file():
            data = np.load(path)
            steps, means = data["timesteps"].astype(int), data["results"].mean(axis=1)
            kept = steps <= until if until is not None else np.ones(len(steps), dtype=bool)
            timesteps += steps[kept].tolist()
            returns += means[kept].tolist()
    return {"timesteps": timesteps, "returns": returns}


def _latest_checkpoint(folder: pathlib.Path, run: RunSpec) -> Optional[pathlib.Path]:
    """The newest resumable checkpoint among the run's rl-zoo3 run folders (a killed run's)."""
    for run_folder in reversed(run_folders(folder, run.algo, run.env_id)):
        checkpoint = find_checkpoint(run_folder)
        if checkpoint is not None:
            return checkpoint
    return None


def _saved_settings(run_folder: pathlib.Path, env_id: str) -> Dict[str, str]:
    """The hyperparameters rl-zoo3 saved with the run (``<env>/config.yml``), values as text."""
    import yaml

    path = run_folder / env_id / "config.yml"
    if not path.is_file():
        return {}
    # rl-zoo3 writes the settings as a list of [key, value] pairs (a dumped OrderedDict)
    loaded = yaml.load(path.read_text(), Loader=yaml.UnsafeLoader)
    pairs = loaded.items() if isinstance(loaded, dict) else loaded
    return {str(key): str(value) for key, value in pairs}


def run_folders(folder: pathlib.Path, algo: str, env_id: str) -> List[pathlib.Path]:
    """The ``<folder>/<algo>/<env>_<id>`` run folders rl-zoo3 made, oldest first."""
    return sorted((folder / algo).glob(f"{env_id}_*"), key=lambda path: int(path.name.rsplit("_", 1)[1]))


def latest_run_folder(folder: pathlib.Path, algo: str, env_id: str) -> pathlib.Path:
    """The newest ``<folder>/<algo>/<env>_<id>`` run folder rl-zoo3 made (its own ``get_latest_run_id``)."""
    from rl_zoo3.utils import get_latest_run_id

    run_id = get_latest_run_id(str(folder / algo), env_id)
    if run_id == 0:
        raise RuntimeError(f"train.py left no run folder {folder / algo / (env_id + '_<id>')}")
    return folder / algo / f"{env_id}_{run_id}"


def _trained_model(folder: pathlib.Path, run: RunSpec) -> Optional[pathlib.Path]:
    """The final model of the run's newest rl-zoo3 run folder, if training finished there."""
    try:
        model = latest_run_folder(folder, run.algo, run.env_id) / f"{run.env_id}.zip"
    except RuntimeError:
        return None
    return model if model.is_file() else None


def run_one(spec: Dict[str, Any], root: str, after: Any = None, allow_dirty: bool = False) -> Dict[str, Any]:
    """Train and evaluate one run; its summary (what :func:`run_grid` writes).

    :param spec: the :class:`RunSpec` as a dict (what crosses to a Ray worker)
    :param root: the folder the run's relative paths start from
    :param after: ignored: the result of the run that trains this run's model (``model_from``),
        which Ray waits for before it starts this one
    :param allow_dirty: run from a checkout whose tracked files differ from its commit (recorded
        in the summary); without it such a run raises before anything runs
    """
    run = RunSpec(**spec)
    root_path = pathlib.Path(root)
    folder, model_folder = run.log_folder(root_path), run.model_folder(root_path)
    trained = _trained_model(model_folder, run)
    if trained is None and run.model_from is not None:  # nothing runs here: no log folder, no commit
        if run.summary_from is not None and (root_path / run.summary_from).is_file():
            return _summary_taken_from(run, root_path / run.summary_from)
        raise RuntimeError(f"model_from {run.model_from!r}: no trained model of {run.model_key} in {model_folder}")
    commit = code_commit()  # the code the run starts with
    if not is_clean(commit) and not allow_dirty:
        raise RuntimeError(
            f"the code runs at {commit} ({SOURCE_ROOT}): commit its changes first, or pass --allow-dirty"
            " (recorded in the summary)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    train_seconds = None
    if trained is None:  # a run whose model exists (its evaluation failed, or it was placed there) is not retrained
        arguments = train_arguments(run, folder, checkpoint=_latest_checkpoint(folder, run))
        train_seconds = round(_run_module(root_path, TRAIN_MODULE, arguments, folder / "train.log", append=True), 1)
    run_folder = latest_run_folder(model_folder, run.algo, run.env_id)
    parts = run_parts(run_folder)
    output = folder / "evaluation.json"
    evaluate_seconds = _run_module(
        root_path, EVALUATE_MODULE, evaluate_arguments(run, model_folder, output), folder / "evaluate.log"
    )
    evaluation = next(iter(json.loads(output.read_text())["results"].values()))
    settings = _saved_settings(run_folder, run.env_id)
    if run.n_timesteps is not None:  # rl-zoo3 saves the zoo entry's budget, not the -n that overrode it
        settings["n_timesteps"] = str(run.n_timesteps)
    return {
        "key": run.key,
        **dataclasses.asdict(run),
        # the commit of this call (kept under its old name: the summaries before train_commits)
        "commit": commit,
        # the commit each training start of the model ran at, first to last (empty: not recorded,
        # a model trained before train.py recorded it)
        "train_commits": [c for part, _ in parts for c in train_commits(part)],
        "evaluate_commit": commit,
        "allow_dirty": allow_dirty,
        "host": platform.node(),
        "settings": settings,
        "evaluation": evaluation,
        "learning_curve": _learning_curve(run_folder),
        # the steps of the checkpoints the run was continued from (empty: trained in one go)
        "resumed_at_steps": [until for _, until in parts[:-1]],
        "wall_time_s": {
            # the train.py call of this start (None where the model was there already); for a run
            # continued from a checkpoint, the last part only
            "train": train_seconds,
            # every part's up to the checkpoint the next continued from, and the last part's (None
            # where unknown: checkpoints written before they recorded it, or no training here)
            "train_total": _total_train_seconds(run_folder, train_seconds),
            "evaluate": round(evaluate_seconds, 1),
        },
    }


def _summary_taken_from(run: RunSpec, path: pathlib.Path) -> Dict[str, Any]:
    """The summary of a run that evaluates another grid's model in the way that grid's own run did,
    where the model is not on this machine: that run's evaluation, settings and learning curve (the
    same model, episodes and seeds: the same numbers), under this run's key and specification.

    :param run: the evaluating run (its ``summary_from`` names ``path``)
    :param path: the other grid's summary
    """
    source = json.loads(path.read_text())
    return {
        **source,
        "key": run.key,
        **dataclasses.asdict(run),
        # nothing ran here: the evaluation is the other grid's, made with its commit on its host
        "wall_time_s": {"train": None, "train_total": None, "evaluate": None},
    }


def write_summary(path: pathlib.Path, summary: Dict[str, Any]) -> None:
    """Write a run's summary atomically (a half-written file would count as a finished run)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".json.partial")
    partial.write_text(json.dumps(summary, indent=1) + "\n")
    os.replace(partial, path)


def run_grid(
    runs: List[RunSpec],
    root: pathlib.Path,
    address: Optional[str] = None,
    num_cpus: Optional[int] = None,
    progress: bool = True,
    allow_dirty: bool = False,
) -> Dict[str, Any]:
    """Run every unfinished run of a grid as a Ray task.

    :param runs: the grid's runs (:func:`~sb3_secbad.experiments.grid.load_grid`)
    :param root: the folder the runs' relative paths start from
    :param address: a running Ray cluster to join (``None``: a local instance)
    :param num_cpus: CPUs of the local instance (``None``: all the machine's; ignored with ``address``)
    :param progress: show a progress bar over the runs
    :param allow_dirty: let runs start from code with uncommitted changes, or from an installed
        package (no commit: :func:`run_one`)
    :return: ``finished``, ``skipped`` (run keys) and ``failed`` (run key -> traceback)
    """
    import ray
    from tqdm.auto import tqdm

    root = pathlib.Path(root)
    pending = [run for run in runs if not run.summary_path(root).exists()]
    report: Dict[str, Any] = {
        "finished": [],
        "skipped": [run.key for run in runs if run.summary_path(root).exists()],
        "failed": {},
    }
    if not pending:
        return report
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, logging_level="WARNING")
        else:
            ray.init(address=address, logging_level="WARNING")
    task = ray.remote(num_cpus=1, max_retries=0)(run_one)
    # first the evaluations of models trained already (minutes), then the runs that train, then the
    # evaluations of models they train, each after its trainer (Ray holds a task until its
    # arguments exist); a model of a grid not run here (model_logs) is there or not
    # (runs of several grids: a model is known by its grid's logs folder and its key)
    trainers: Dict[Tuple[str, str], Any] = {}
    futures: Dict[Any, RunSpec] = {}

    def trainer_of(run: RunSpec) -> Tuple[str, str]:
        return (run.model_logs or run.logs, run.model_key)

    training = {(run.logs, run.key) for run in pending if run.model_from is None}
    for run in pending:
        if run.model_from is not None and trainer_of(run) not in training:
            futures[task.remote(dataclasses.asdict(run), str(root), None, allow_dirty)] = run
    for run in pending:
        if run.model_from is None:
            trainers[(run.logs, run.key)] = task.remote(dataclasses.asdict(run), str(root), None, allow_dirty)
            futures[trainers[(run.logs, run.key)]] = run
    for run in pending:
        if run.model_from is not None and trainer_of(run) in training:
            futures[task.remote(dataclasses.asdict(run), str(root), trainers[trainer_of(run)], allow_dirty)] = run
    try:
        with tqdm(total=len(futures), desc="runs", unit="run", disable=not progress) as bar:
            while futures:
                (done,), _ = ray.wait(list(futures), num_returns=1)
                run = futures.pop(done)
                try:
                    write_summary(run.summary_path(root), ray.get(done))
                    report["finished"].append(run.key)
                except Exception as error:  # a failed run is reported and the others go on
                    report["failed"][run.key] = "".join(traceback.format_exception(error))
                    bar.write(f"run {run.key} failed:\n{report['failed'][run.key]}")
                bar.update(1)
    finally:
        if started_here:
            ray.shutdown()
    return report
