"""Write the synthetic traces shipped in ``envs/rtc/trace_files`` (both formats), reproducibly.

    python -m envs.rtc.make_traces [--out FOLDER] [--seed 0]

- ``staircase.json``: 3 -> 1 -> 0.5 -> 2 -> 4 Mbps, 15 s each, RTT 80/80/200/40/120 ms, no loss;
- ``random_<seed>.json``: 60 s of segments drawn like SeCBAD-RTC-v0's contexts (capacity log-uniform in
  0.2..6 Mbps, RTT uniform in 20..400 ms, lengths max(int(N(80, 20)), 10) steps of 200 ms), 1% random
  loss in every other segment;
- ``staircase.mahi`` and ``random_<seed>.mahi``: the same capacities as MahiMahi delivery
  opportunities (segment boundaries rounded to whole seconds, so that 1000 ms bins recover them).
"""

import argparse
import pathlib
from typing import Tuple

import numpy as np

from envs.rtc.traces import LinkTrace, mahimahi_from_capacity, save_alphartc_trace, save_mahimahi_trace

#: where the shipped traces live
TRACE_FOLDER = pathlib.Path(__file__).resolve().parent / "trace_files"


def staircase_trace() -> LinkTrace:
    """Five 15-second steps of capacity and RTT."""
    return LinkTrace(
        durations=np.full(5, 15.0),
        capacity_bps=np.array([3.0, 1.0, 0.5, 2.0, 4.0]) * 1e6,
        rtt=np.array([80.0, 80.0, 200.0, 40.0, 120.0]) / 1000.0,
        loss=np.zeros(5),
        name="staircase",
    )


def random_trace(seed: int, total_s: float = 60.0, whole_seconds: bool = False) -> LinkTrace:
    """Segments drawn like SeCBAD-RTC-v0's default context process (module docstring)."""
    rng = np.random.default_rng(seed)
    durations, capacities, rtts, losses = [], [], [], []
    elapsed = 0.0
    while elapsed < total_s:
        duration = max(int(rng.normal(80, 20)), 10) * 0.2
        if whole_seconds:
            duration = float(max(round(duration), 1))
        duration = min(duration, total_s - elapsed)
        durations.append(round(duration, 3))
        capacities.append(round(float(np.exp(rng.uniform(np.log(200.0), np.log(6000.0))))) * 1000.0)
        rtts.append(round(float(rng.uniform(20.0, 400.0))) / 1000.0)
        losses.append(0.01 if len(losses) % 2 else 0.0)
        elapsed += durations[-1]
    return LinkTrace(np.array(durations), np.array(capacities), np.array(rtts), np.array(losses), name=f"random_{seed}")


def write_traces(folder: pathlib.Path, seed: int = 0) -> Tuple[pathlib.Path, ...]:
    """Write the four traces into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, trace, mahimahi in (
        ("staircase", staircase_trace(), staircase_trace()),
        (f"random_{seed}", random_trace(seed), random_trace(seed, whole_seconds=True)),
    ):
        save_alphartc_trace(trace, folder / f"{name}.json")
        save_mahimahi_trace(
            mahimahi_from_capacity(mahimahi.durations * 1000.0, mahimahi.capacity_bps), folder / f"{name}.mahi"
        )
        written += [folder / f"{name}.json", folder / f"{name}.mahi"]
    return tuple(written)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(TRACE_FOLDER), help="folder to write to")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random trace")
    args = parser.parse_args()
    for path in write_traces(pathlib.Path(args.out), args.seed):
        print(path)


if __name__ == "__main__":
    main()
