"""Which code made a result: the checkout's commit, recorded where models are trained and evaluated."""

import pathlib
import subprocess
from typing import List

#: one line per training start in an rl-zoo3 run folder: the commit the training ran at
TRAIN_COMMIT_FILE = "train_commit.txt"
#: the commit string of a checkout whose tracked files differ from its commit
DIRTY_SUFFIX = "-dirty"
#: the folder above the package: the checkout, where the package runs from one (an editable install)
SOURCE_ROOT = pathlib.Path(__file__).resolve().parents[1]


def checkout_commit(root: pathlib.Path) -> str:
    """The checkout's commit, with ``-dirty`` when tracked files differ from it (``unknown`` outside git)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=root, capture_output=True).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit.strip() + (DIRTY_SUFFIX if dirty else "")


def code_commit() -> str:
    """The commit of the code running now: the checkout's (:func:`checkout_commit`) where the package
    runs from the top of one, ``unknown`` where it runs installed (a package in a virtual
    environment inside some checkout is not that checkout's code)."""
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"], cwd=SOURCE_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return checkout_commit(SOURCE_ROOT) if pathlib.Path(top).resolve() == SOURCE_ROOT else "unknown"


def is_clean(commit: str) -> bool:
    """Whether a recorded commit names a clean tree (not ``-dirty``, not ``unknown``)."""
    return commit != "unknown" and not commit.endswith(DIRTY_SUFFIX)


def record_train_commit(run_folder: pathlib.Path) -> str:
    """Append the commit of the code running (:func:`code_commit`) to the run folder's
    :data:`TRAIN_COMMIT_FILE` (one line per training start: a run resumed from a checkpoint has one
    per part) and return it."""
    commit = code_commit()
    run_folder = pathlib.Path(run_folder)
    run_folder.mkdir(parents=True, exist_ok=True)
    with open(run_folder / TRAIN_COMMIT_FILE, "a") as file:
        file.write(commit + "\n")
    return commit


def train_commits(run_folder: pathlib.Path) -> List[str]:
    """The commits a run folder was trained at, first to last (empty where none was recorded)."""
    path = pathlib.Path(run_folder) / TRAIN_COMMIT_FILE
    return path.read_text().split() if path.is_file() else []
