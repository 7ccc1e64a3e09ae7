"""Is the per-step cost flat over a whole training run? Reads the Monitor files of finished runs
(rl-zoo3 run folders) and prints, per tenth of each run, the wall seconds per 10,000 env steps
(all envs together), and the ratio of the last tenth to the first (prints; asserts nothing).

A cost that grew with the number of steps trained (a buffer scanned whole, a table grown with the
run) would show as a rising column; periodic evaluations and the VAE updates are spread evenly
over a run, so they do not.

Usage: ``python benchmarks/bench_step_cost.py RUN_FOLDER [RUN_FOLDER ...]`` (each with
``0.monitor.csv``, ``1.monitor.csv``, ...)
"""

import argparse
import pathlib
from typing import List, Tuple

import numpy as np
import pandas as pd

#: parts of a run the steps are split into
N_PARTS = 10


def episode_ends(folder: pathlib.Path) -> Tuple[np.ndarray, np.ndarray]:
    """Cumulative env steps (all envs) and wall seconds since the start at every episode end,
    in time order, from the run's Monitor files."""
    frames = [pd.read_csv(path, skiprows=1) for path in sorted(folder.glob("*.monitor.csv"))]
    if not frames:
        raise SystemExit(f"{folder}: no *.monitor.csv files (expected an rl-zoo3 run folder)")
    episodes = pd.concat(frames).sort_values("t")
    return episodes["l"].cumsum().to_numpy(), episodes["t"].to_numpy()


def seconds_per_part(steps: np.ndarray, seconds: np.ndarray, n_parts: int = N_PARTS) -> List[float]:
    """Wall seconds per 10,000 steps in each of ``n_parts`` equal spans of steps."""
    edges = np.linspace(0, steps[-1], n_parts + 1)
    times = np.interp(edges, np.concatenate([[0], steps]), np.concatenate([[0.0], seconds]))
    return list(np.diff(times) / np.diff(edges) * 1e4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="rl-zoo3 run folders")
    args = parser.parse_args()
    print(f"{'run':<60}" + "".join(f"{f'{i + 1}/10':>7}" for i in range(N_PARTS)) + "   last/first")
    for folder in args.runs:
        costs = seconds_per_part(*episode_ends(folder))
        name = "/".join(folder.parts[-3:])
        print(f"{name:<60}" + "".join(f"{cost:>7.1f}" for cost in costs) + f"{costs[-1] / costs[0]:>13.2f}")


if __name__ == "__main__":
    main()
