"""Decide whether one detection setting beats another on the same episodes: paired permutation
tests of the pooled F1, G*_t accuracy, false alarms and return (prints; asserts nothing).

    python benchmarks/paired_detection_test.py \\
        --pair logs/test_s0_codebook.json logs/test_s0_tau.json \\
        --pair logs/test_s1_codebook.json logs/test_s1_tau.json --labels codebook "tau 0.25"

Each ``--pair A B`` is two ``bench_detection_by_change.py --json`` outputs of one trained model
under two settings (or two models) on the same seeded episodes; the pairs are the trained seeds.
Every episode of every pair is one unit measured under both settings. A metric is pooled over all
units from their counts (as ``evaluate.py`` pools them), and its difference A - B is tested by
flipping each unit's two measurements (:func:`sb3_secbad.experiments.significance.paired_claim`),
with Holm's correction over the printed metrics. The verdict is conditional on the trained seeds
given: with 3 seeds, a test over seeds (an exact sign test) cannot go below p = 1/8 one-sided.
"""

import argparse
import json
import pathlib
from typing import Any, Callable, Dict, List, Tuple

import numpy as np

from sb3_secbad.experiments.significance import Claim, correct, paired_claim

#: the columns of a unit's row, as ``bench_detection_by_change.py`` writes them
COLUMNS = ("n_changes", "n_detections", "n_matched", "n_steps", "map_accuracy", "return")
CHANGES, DETECTIONS, MATCHED, STEPS, ACCURACY, RETURN = range(len(COLUMNS))
#: where a result's per-episode rows live: the trajectory posterior's G*_t, its held G*_t, the bound's
ESTIMATES = {"map": (), "held": ("held",), "bound": ("bound",), "bound-held": ("bound", "held")}


def pooled_f1(rows: np.ndarray) -> np.ndarray:
    """F1 on effective changes from the summed counts of ``(..., n, k)`` rows (no detection: precision 1)."""
    changes, detections, matched = (rows[..., column].sum(-1) for column in (CHANGES, DETECTIONS, MATCHED))
    precision = np.where(detections > 0, matched / np.maximum(detections, 1), 1.0)
    recall = np.where(changes > 0, matched / np.maximum(changes, 1), 1.0)
    return np.where(precision + recall > 0, 2 * precision * recall / np.maximum(precision + recall, 1e-12), 0.0)


def pooled_accuracy(rows: np.ndarray) -> np.ndarray:
    """The share of steps with G*_t = G_t, over all steps of the rows."""
    return (rows[..., ACCURACY] * rows[..., STEPS]).sum(-1) / rows[..., STEPS].sum(-1)


def pooled_false_alarms(rows: np.ndarray) -> np.ndarray:
    """Unmatched detections per 100 steps, over all steps of the rows."""
    return 100.0 * (rows[..., DETECTIONS] - rows[..., MATCHED]).sum(-1) / rows[..., STEPS].sum(-1)


def mean_return(rows: np.ndarray) -> np.ndarray:
    return rows[..., RETURN].mean(-1)


#: the metrics tested, each with the direction that is better
METRICS: Dict[str, Tuple[Callable[[np.ndarray], np.ndarray], str]] = {
    "F1 (effective)": (pooled_f1, "higher"),
    "G*_t accuracy": (pooled_accuracy, "higher"),
    "false alarms / 100": (pooled_false_alarms, "lower"),
    "return": (mean_return, "higher"),
}


def episode_rows(path: pathlib.Path, estimate: str) -> Tuple[np.ndarray, Dict[str, Any]]:
    """The ``(n_episodes, len(COLUMNS))`` rows of the one model in a saved JSON, and its settings."""
    output = json.loads(path.read_text())
    results = output.get("results", {})
    if len(results) != 1:
        raise SystemExit(f"{path}: expected the results of one model, got {len(results)}")
    result = next(iter(results.values()))
    for key in ESTIMATES[estimate]:
        if key not in result:
            raise SystemExit(f"{path}: no {key!r} results for --estimate {estimate}")
        result = result[key]
    if "episodes" not in result:
        raise SystemExit(f"{path}: no per-episode rows; rerun bench_detection_by_change.py at this commit")
    episodes = result["episodes"]
    settings = {key: output.get(key) for key in ("env", "seed", "n_episodes", "tolerance")}
    return np.array([[row[column] for column in COLUMNS] for row in episodes]), settings


def paired_units(pairs: List[List[str]], estimate: str) -> Tuple[np.ndarray, np.ndarray, List[Tuple[np.ndarray, np.ndarray]]]:
    """Every episode of every pair as one unit: the stacked rows under A and under B, and each pair's."""
    per_pair = []
    for first, second in pairs:
        a, settings_a = episode_rows(pathlib.Path(first), estimate)
        b, settings_b = episode_rows(pathlib.Path(second), estimate)
        if settings_a != settings_b:
            raise SystemExit(f"--pair {first} {second}: expected the same episodes, got {settings_a} and {settings_b}")
        per_pair.append((a, b))
    return np.concatenate([a for a, _ in per_pair]), np.concatenate([b for _, b in per_pair]), per_pair


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pair", nargs=2, action="append", required=True, metavar=("A", "B"), help="JSONs of one seed")
    parser.add_argument("--labels", nargs=2, default=("A", "B"), help="names of the two settings")
    parser.add_argument("--estimate", choices=sorted(ESTIMATES), default="map", help="which G*_t to score")
    parser.add_argument("--n-resamples", type=int, default=100_000, help="random flips (exact below 2**n)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random flips")
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args()
    a, b, per_pair = paired_units(args.pair, args.estimate)
    first, second = args.labels
    claims: List[Claim] = []
    rows = []
    for name, (statistic, better) in METRICS.items():
        tested = paired_claim(a, b, statistic, args.n_resamples, args.seed)
        claims.append(tested)
        rows.append(
            {
                "metric": name,
                "better": better,
                first: float(statistic(a)),
                second: float(statistic(b)),
                "per_seed": [[float(statistic(x)), float(statistic(y))] for x, y in per_pair],
            }
        )
    correct(claims)
    print(f"{len(per_pair)} seeds, {a.shape[0]} paired episodes, G*_t {args.estimate}; Holm over {len(claims)} metrics")
    print(f"{'metric':>20}{first:>12}{second:>12}{'p A>B':>9}{'p A<B':>9}  verdict   per seed (A / B)")
    for row, tested in zip(rows, claims):
        row.update(tested.as_dict())
        verdict = {"holds": f"{first} higher", "reversed": f"{first} lower"}.get(tested.verdict, "not decided")
        row["verdict"] = verdict
        seeds = ", ".join(f"{x:.2f} / {y:.2f}" for x, y in row["per_seed"])
        print(
            f"{row['metric']:>20}{row[first]:>12.3f}{row[second]:>12.3f}{tested.adjusted_greater:>9.4f}"
            f"{tested.adjusted_less:>9.4f}  {verdict} ({row['better']} is better)   {seeds}"
        )
    if args.json:
        output = {
            "pairs": args.pair,
            "labels": args.labels,
            "estimate": args.estimate,
            "n_units": int(a.shape[0]),
            "rows": rows,
        }
        pathlib.Path(args.json).write_text(json.dumps(output, indent=2))


if __name__ == "__main__":
    main()
