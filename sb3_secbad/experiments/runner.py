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
from typing import Any, Dict, List, Optional

import numpy as np

from sb3_secbad.experiments.grid import RunSpec

#: episodes of each of rl-zoo3's periodic evaluations (the learning curve's points)
CURVE_EPISODES = 5
#: lines of a failed script's output kept in the error
_ERROR_TAIL_LINES = 40


def find_checkout(start: Optional[pathlib.Path] = None) -> pathlib.Path:
    """The checkout the grid runs in: ``start`` (default: the working directory) or the first of
    its parents that has ``train.py``, ``evaluate.py`` and ``zoo_configs/``."""
    start = pathlib.Path.cwd() if start is None else pathlib.Path(start)
    for folder in (start, *start.resolve().parents):
        if (folder / "train.py").is_file() and (folder / "evaluate.py").is_file() and (folder / "zoo_configs").is_dir():
            return folder.resolve()
    raise ValueError(f"checkout: expected a folder with train.py, evaluate.py and zoo_configs/ at or above {str(start)!r}")


def _zoo_values(values: Dict[str, Any]) -> List[str]:
    """``key:value`` arguments of rl-zoo3's ``--env-kwargs`` / ``-params``: a string is a Python
    expression already (rl-zoo3 evaluates it), anything else is written as its ``repr``."""
    return [f"{key}:{value if isinstance(value, str) else repr(value)}" for key, value in values.items()]


def train_arguments(spec: RunSpec, folder: pathlib.Path) -> List[str]:
    """The ``train.py`` arguments of a run."""
    arguments = ["--algo", spec.algo, "--env", spec.env_id, "--seed", str(spec.seed), "-f", str(folder)]
    arguments += ["--num-threads", "1", "--eval-freq", str(spec.eval_freq), "--eval-episodes", str(CURVE_EPISODES)]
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
    return arguments


def _run_script(root: pathlib.Path, script: str, arguments: List[str], log: pathlib.Path) -> float:
    """Run a checkout script at one thread, its output to ``log``; the wall time in seconds."""
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.perf_counter()
    with open(log, "w") as output:
        process = subprocess.run(
            [sys.executable, script, *arguments], cwd=root, stdout=output, stderr=subprocess.STDOUT, env=environment
        )
    if process.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-_ERROR_TAIL_LINES:])
        raise RuntimeError(f"{script} exited with status {process.returncode} (log: {log}):\n{tail}")
    return time.perf_counter() - start


def _commit(root: pathlib.Path) -> str:
    """The checkout's commit, with ``-dirty`` when tracked files differ from it (``unknown`` outside git)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=root).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit.strip() + ("-dirty" if dirty else "")


def _learning_curve(run_folder: pathlib.Path) -> Dict[str, List[float]]:
    """rl-zoo3's periodic evaluations of a run (``evaluations.npz``): steps and mean return."""
    path = run_folder / "evaluations.npz"
    if not path.is_file():
        return {"timesteps": [], "returns": []}
    data = np.load(path)
    return {"timesteps": data["timesteps"].astype(int).tolist(), "returns": data["results"].mean(axis=1).tolist()}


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


def latest_run_folder(folder: pathlib.Path, algo: str, env_id: str) -> pathlib.Path:
    """The newest ``<folder>/<algo>/<env>_<id>`` run folder rl-zoo3 made."""
    runs = sorted((folder / algo).glob(f"{env_id}_*"), key=lambda path: int(path.name.rsplit("_", 1)[1]))
    if not runs:
        raise RuntimeError(f"train.py left no run folder {folder / algo / (env_id + '_<id>')}")
    return runs[-1]


def _trained_model(folder: pathlib.Path, run: RunSpec) -> Optional[pathlib.Path]:
    """The final model of the run's newest rl-zoo3 run folder, if training finished there."""
    try:
        model = latest_run_folder(folder, run.algo, run.env_id) / f"{run.env_id}.zip"
    except RuntimeError:
        return None
    return model if model.is_file() else None


def run_one(spec: Dict[str, Any], root: str) -> Dict[str, Any]:
    """Train and evaluate one run; its summary (what :func:`run_grid` writes).

    :param spec: the :class:`RunSpec` as a dict (what crosses to a Ray worker)
    :param root: the checkout
    """
    run = RunSpec(**spec)
    root_path = pathlib.Path(root)
    folder = run.log_folder(root_path)
    folder.mkdir(parents=True, exist_ok=True)
    commit = _commit(root_path)  # the code the run starts with
    trained = _trained_model(folder, run)
    train_seconds = None
    if trained is None:  # a run whose model exists (its evaluation failed, or it was placed there) is not retrained
        train_seconds = round(_run_script(root_path, "train.py", train_arguments(run, folder), folder / "train.log"), 1)
    run_folder = latest_run_folder(folder, run.algo, run.env_id)
    output = folder / "evaluation.json"
    evaluate_seconds = _run_script(root_path, "evaluate.py", evaluate_arguments(run, folder, output), folder / "evaluate.log")
    evaluation = next(iter(json.loads(output.read_text())["results"].values()))
    settings = _saved_settings(run_folder, run.env_id)
    if run.n_timesteps is not None:  # rl-zoo3 saves the zoo entry's budget, not the -n that overrode it
        settings["n_timesteps"] = str(run.n_timesteps)
    return {
        "key": run.key,
        **dataclasses.asdict(run),
        "commit": commit,
        "host": platform.node(),
        "settings": settings,
        "evaluation": evaluation,
        "learning_curve": _learning_curve(run_folder),
        # train: None where the model was there already (trained before this grid ran)
        "wall_time_s": {"train": train_seconds, "evaluate": round(evaluate_seconds, 1)},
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
) -> Dict[str, Any]:
    """Run every unfinished run of a grid as a Ray task.

    :param runs: the grid's runs (:func:`~sb3_secbad.experiments.grid.load_grid`)
    :param root: the checkout
    :param address: a running Ray cluster to join (``None``: a local instance)
    :param num_cpus: CPUs of the local instance (``None``: all the machine's; ignored with ``address``)
    :param progress: show a progress bar over the runs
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
    futures = {task.remote(dataclasses.asdict(run), str(root)): run for run in pending}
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
