"""Decide whether one detection setting beats another on the same episodes (prints; asserts nothing).

    python benchmarks/paired_detection_test.py --labels codebook "tau 0.25" \\
        --a logs/test_s0_codebook.json logs/test_s1_codebook.json logs/test_s2_codebook.json \\
        --b logs/test_s0_tau.json logs/test_s1_tau.json logs/test_s2_tau.json

``--a`` and ``--b`` are ``bench_detection_by_change.py --json`` outputs of the two settings, one
per trained seed, all on the same seeded episodes. Per metric (F1 and G*_t accuracy on effective
changes, each also as a share of the detection bound's on the same episodes; false alarms per 100
steps; the return) two tests, each with Holm's correction over the ``--metrics`` family:

- **over seeds**: the exact Mann-Whitney test of the per-seed values
  (:func:`sb3_secbad.experiments.significance.claim`). It is the test of a claim about the
  settings; 3 seeds against 3 cannot decide it (complete separation is p = 0.05), 4 against 4 can
  (1/70) for a family of up to 3 metrics.
- **over episodes**, where ``--a`` and ``--b`` are the same trained models in the same order (two
  evaluation-time options of each: :func:`model_identity` names each JSON's model by the path
  ``bench_detection_by_change.py`` recorded, by its label where that is ``ALGO:PATH``, and
  otherwise not at all, so that two models under one label are not taken for one) and the JSONs
  kept per-episode counts: every episode of every
  seed is one unit measured under both settings, the metric is pooled over the units from their
  counts (as ``evaluate.py`` pools them), and the difference is tested by flipping each unit's two
  measurements (:func:`sb3_secbad.experiments.significance.paired_claim`). Its verdict holds for
  these trained models, not for other seeds.
"""

import argparse
import json
import pathlib
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from sb3_secbad.experiments.significance import Claim, claim, correct, paired_claim

#: the columns of a unit's row, as ``bench_detection_by_change.py`` writes them; the bound's
#: columns (the same but the return) follow the model's
COLUMNS = ("n_changes", "n_detections", "n_matched", "n_steps", "map_accuracy", "return")
CHANGES, DETECTIONS, MATCHED, STEPS, ACCURACY, RETURN = range(len(COLUMNS))
BOUND = len(COLUMNS)  # the offset of the bound's columns
#: the model's G*_t and the bound's beside it: the trajectory posterior's and its held reading
ESTIMATES = {"map": ((), ("bound",)), "held": (("held",), ("bound", "held"))}


def pooled_f1(rows: np.ndarray, offset: int = 0) -> np.ndarray:
    """F1 on effective changes from the summed counts of ``(..., n, k)`` rows (no detection: precision 1)."""
    changes, detections, matched = (rows[..., offset + column].sum(-1) for column in (CHANGES, DETECTIONS, MATCHED))
    precision = np.where(detections > 0, matched / np.maximum(detections, 1), 1.0)
    recall = np.where(changes > 0, matched / np.maximum(changes, 1), 1.0)
    return np.where(precision + recall > 0, 2 * precision * recall / np.maximum(precision + recall, 1e-12), 0.0)


def pooled_accuracy(rows: np.ndarray, offset: int = 0) -> np.ndarray:
    """The share of steps with G*_t = G_t, over all steps of the rows."""
    steps = rows[..., offset + STEPS]
    return (rows[..., offset + ACCURACY] * steps).sum(-1) / steps.sum(-1)


def pooled_false_alarms(rows: np.ndarray) -> np.ndarray:
    """Unmatched detections per 100 steps, over all steps of the rows."""
    return 100.0 * (rows[..., DETECTIONS] - rows[..., MATCHED]).sum(-1) / rows[..., STEPS].sum(-1)


def mean_return(rows: np.ndarray) -> np.ndarray:
    return rows[..., RETURN].mean(-1)


def f1_ratio(rows: np.ndarray) -> np.ndarray:
    """The pooled F1 as a share of the bound's on the same episodes (the goal's F1 criterion)."""
    return pooled_f1(rows) / pooled_f1(rows, BOUND)


def accuracy_ratio(rows: np.ndarray) -> np.ndarray:
    """The pooled G*_t accuracy as a share of the bound's."""
    return pooled_accuracy(rows) / pooled_accuracy(rows, BOUND)


#: the metrics tested: the pooled statistic of the rows, the direction that is better, and where
#: the result's summary holds it (the seed-level test's values; ``ratio``: over the bound's)
METRICS: Dict[str, Tuple[Callable[[np.ndarray], np.ndarray], str, Tuple[str, ...]]] = {
    "F1 x the bound's": (f1_ratio, "higher", ("ratio", "f1_effective")),
    "G*_t x the bound's": (accuracy_ratio, "higher", ("ratio", "map_accuracy_effective")),
    "F1 (effective)": (pooled_f1, "higher", ("detection", "f1_effective")),
    "G*_t accuracy": (pooled_accuracy, "higher", ("detection", "map_accuracy_effective")),
    "false alarms / 100": (pooled_false_alarms, "lower", ("detection", "false_alarms_per_100_effective")),
    "return": (mean_return, "higher", ("return_mean",)),
}


def load_result(path: pathlib.Path, estimate: str) -> Tuple[Dict[str, Any], Dict[str, Any], Dict[str, Any]]:
    """The one model's result of a saved JSON at ``estimate`` (with the model's return), the
    bound's beside it, and the JSON's episode settings."""
    output = json.loads(path.read_text())
    results = output.get("results", {})
    if len(results) != 1:
        raise SystemExit(f"{path}: expected the results of one model, got {len(results)}")
    (result,) = results.values()
    found = []
    for keys in ESTIMATES[estimate]:
        part = result
        for key in keys:
            if key not in part:
                raise SystemExit(f"{path}: no {key!r} results for --estimate {estimate} (--hold-margin, the bound)")
            part = part[key]
        found.append(part)
    model, bound = found
    settings = {key: output.get(key) for key in ("env", "seed", "n_episodes", "tolerance")}
    return (
        {**model, "return_mean": result.get("return_mean"), "name": model_identity(*next(iter(results.items())))},
        bound,
        settings,
    )


def model_identity(label: str, result: Dict[str, Any]) -> Optional[str]:
    """Which trained model a saved result measured: the model path ``bench_detection_by_change.py``
    recorded (``result["model"]``), else the label where it is the default ``ALGO:PATH``, else None
    (a label alone, such as ``secbad_ppo``, names no model: two JSONs under it may hold different ones)."""
    if "model" in result:
        return str(result["model"])
    return label if ":" in label else None


def summary_value(model: Dict[str, Any], bound: Dict[str, Any], keys: Tuple[str, ...]) -> float:
    """A metric from a result's summary: ``("ratio", KEY)`` is the model's detection KEY over the bound's."""
    if keys[0] == "ratio":
        return float(model["detection"][keys[1]] / bound["detection"][keys[1]])
    value: Any = model
    for key in keys:
        value = value[key]
    return float(value)


def episode_rows(model: Dict[str, Any], bound: Dict[str, Any]) -> Optional[np.ndarray]:
    """The ``(n_episodes, 11)`` per-episode rows of the model with the bound's beside (None: a JSON
    written before they were kept)."""
    if "episodes" not in model or "episodes" not in bound:
        return None
    own = [[row[column] for column in COLUMNS] for row in model["episodes"]]
    ceiling = [[row[column] for column in COLUMNS[:-1]] for row in bound["episodes"]]
    return np.concatenate([np.array(own), np.array(ceiling)], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", nargs="+", required=True, metavar="JSON", help="the first setting, one JSON per seed")
    parser.add_argument("--b", nargs="+", required=True, metavar="JSON", help="the second setting, one JSON per seed")
    parser.add_argument("--labels", nargs=2, default=("A", "B"), help="names of the two settings")
    parser.add_argument("--estimate", choices=sorted(ESTIMATES), default="map", help="which G*_t to score")
    parser.add_argument("--n-resamples", type=int, default=100_000, help="random flips (exact below 2**n)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random flips")
    parser.add_argument(
        "--metrics", nargs="+", choices=list(METRICS), default=list(METRICS), help="the family Holm corrects over"
    )
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args()
    first, second = args.labels
    sides = [[load_result(pathlib.Path(path), args.estimate) for path in paths] for paths in (args.a, args.b)]
    settings = {json.dumps(one) for side in sides for _, _, one in side}
    if len(settings) != 1:
        raise SystemExit(f"--a, --b: expected every JSON on the same episodes, got {sorted(settings)}")
    rows = [[episode_rows(model, bound) for model, bound, _ in side] for side in sides]
    # episode by episode where both sides are the same models in the same order and kept their rows
    names = [[model["name"] for model, _, _ in side] for side in sides]
    same_models = None not in names[0] + names[1] and names[0] == names[1]
    paired = same_models and all(r is not None for side in rows for r in side)
    output_rows, seed_claims, episode_claims = [], [], []
    for name in args.metrics:
        statistic, better, keys = METRICS[name]
        values = [[summary_value(model, bound, keys) for model, bound, _ in side] for side in sides]
        row = {"metric": name, "better": better, first: values[0], second: values[1]}
        seed_claims.append(claim(values[0], values[1]))
        if paired:
            a, b = np.concatenate(rows[0]), np.concatenate(rows[1])
            episode_claims.append(paired_claim(a, b, statistic, args.n_resamples, args.seed))
            row["pooled"] = [float(statistic(a)), float(statistic(b))]
        output_rows.append(row)
    correct(seed_claims)
    if paired:
        correct(episode_claims)
    print(
        f"{first}: {len(args.a)} seeds, {second}: {len(args.b)} seeds; G*_t {args.estimate}; Holm over "
        f"{len(args.metrics)} metrics per test. Seeds: exact Mann-Whitney of the per-seed values."
        + (f" Episodes: {sum(len(r) for r in rows[0])} pairs, flipped one by one (given these seeds)." if paired else "")
    )
    header = f"{'metric':>20}  {first + ' per seed':<28}{second + ' per seed':<28}{'seeds p >':>10}{'p <':>8}"
    print(header + (f"{'pooled A':>10}{'pooled B':>10}{'episodes p >':>14}{'p <':>8}" if paired else ""))
    for index, row in enumerate(output_rows):
        tested = seed_claims[index]
        row["seeds"] = {**tested.as_dict(), "verdict": verdict_of(tested, first)}
        line = (
            f"{row['metric']:>20}  {' '.join(f'{v:.2f}' for v in row[first]):<28}"
            f"{' '.join(f'{v:.2f}' for v in row[second]):<28}{tested.adjusted_greater:>10.4f}{tested.adjusted_less:>8.4f}"
        )
        if paired:
            by_episode = episode_claims[index]
            row["episodes"] = {**by_episode.as_dict(), "verdict": verdict_of(by_episode, first)}
            line += (
                f"{row['pooled'][0]:>10.3f}{row['pooled'][1]:>10.3f}"
                f"{by_episode.adjusted_greater:>14.4f}{by_episode.adjusted_less:>8.4f}"
            )
        print(
            line
            + f"  ({row['better']} is better) seeds: {row['seeds']['verdict']}"
            + (f"; episodes: {row['episodes']['verdict']}" if paired else "")
        )
    if args.json:
        output = {"a": args.a, "b": args.b, "labels": args.labels, "estimate": args.estimate, "rows": output_rows}
        pathlib.Path(args.json).write_text(json.dumps(output, indent=2))


def verdict_of(tested: Claim, first: str) -> str:
    """The claim's verdict in words: the first setting higher, lower, or not decided."""
    return {"holds": f"{first} higher", "reversed": f"{first} lower"}.get(tested.verdict, "not decided")


if __name__ == "__main__":
    main()
