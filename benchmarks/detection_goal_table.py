"""The detection goal of issue 29, per model, from the JSON that ``bench_detection_by_change.py`` wrote.

For each row: the return, F1@5 on effective changes, false alarms per 100 steps, G*_t accuracy
and recall@5 per change-size quartile of the trajectory posterior, beside the exact bound on the
same episodes, and the goal's four criteria:

- F1 >= 0.9 x the bound's;
- recall >= 0.8 in every quartile where the bound's is >= 0.95;
- G*_t accuracy >= 0.9 x the bound's;
- false alarms at most the bound's + 0.3.

Usage::

    python benchmarks/detection_goal_table.py "RTC seed 0=logs/.../test.json" "RTC seed 1=..." [--held]

``--held`` reads the rows with G*_t held until another start wins by the JSON's hold margin (both
sides held), where the JSON has them. ``--map-errors`` adds a second table: where G*_t is wrong, the
fraction of steps in each class of ``sb3_secbad.inference.metrics.map_error_counts`` (late, stale,
early) beside the bound's, for JSONs that record them, and the far parts of stale and early
(``map_error_offsets``: changes missed, false alarms inside a segment) where every row's JSON has
them. Prints Markdown.
"""

import argparse
import json
import pathlib
import sys
from typing import Any, Dict, List, Tuple

from sb3_secbad.inference.metrics import MAP_ERROR_CLASSES

#: the goal's thresholds
F1_RATIO, MAP_RATIO, QUARTILE_RECALL, BOUND_RECALL_FOR_QUARTILE, FALSE_ALARM_MARGIN = 0.9, 0.9, 0.8, 0.95, 0.3


def goal_row(result: Dict[str, Any]) -> Dict[str, Any]:
    """The goal's quantities and criteria for one model's result (``results[label]`` of the JSON)."""
    own, bound = result["detection"], result["bound"]["detection"]
    quartiles = [(q["recall"], b["recall"]) for q, b in zip(result["quartiles"], result["bound"]["quartiles"])]
    f1_ratio = own["f1_effective"] / bound["f1_effective"] if bound["f1_effective"] else float("nan")
    map_ratio = own["map_accuracy_effective"] / bound["map_accuracy_effective"]
    return {
        "return": (result.get("return_mean"), result.get("return_std")),
        "f1": own["f1_effective"],
        "false_alarms": own["false_alarms_per_100_effective"],
        "map": own["map_accuracy_effective"],
        "quartiles": quartiles,
        "bound": (bound["f1_effective"], bound["false_alarms_per_100_effective"], bound["map_accuracy_effective"]),
        "f1_ratio": f1_ratio,
        "map_ratio": map_ratio,
        "met": {
            "f1": f1_ratio >= F1_RATIO,
            "quartiles": all(recall >= QUARTILE_RECALL for recall, limit in quartiles if limit >= BOUND_RECALL_FOR_QUARTILE),
            "map": map_ratio >= MAP_RATIO,
            "false_alarms": own["false_alarms_per_100_effective"]
            <= bound["false_alarms_per_100_effective"] + FALSE_ALARM_MARGIN,
        },
    }


def _result(path: pathlib.Path, held: bool) -> Dict[str, Any]:
    """The JSON's one model result; with ``held``, its held reading beside the bound's held one
    (the return is the same episodes')."""
    results = json.loads(path.read_text())["results"]
    if len(results) != 1:
        raise ValueError(f"{path}: expected one model's result, got {sorted(results)}")
    (result,) = results.values()
    reading = result.get("bound", {}).get("likelihood", "exact")
    if reading != "exact":
        raise ValueError(f"{path}: the goal is against the exact bound, and this bound is the {reading!r} reading")
    if not held:
        return result
    if "held" not in result or "held" not in result["bound"]:
        raise ValueError(f"{path}: expected held readings (bench_detection_by_change.py --hold-margin), got none")
    return {
        **result["held"],
        "return_mean": result.get("return_mean"),
        "return_std": result.get("return_std"),
        "bound": result["bound"]["held"],
    }


def table(rows: List[Tuple[str, Dict[str, Any]]]) -> str:
    """The Markdown table of labelled goal rows."""
    lines = [
        "| model | return | F1 eff | FA/100 | G* acc | recall@5 per quartile (bound's) | bound F1 / FA / G* "
        "| F1 / G* x the bound's | goal: F1 / quartiles / G* / FA |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, row in rows:
        mean, std = row["return"]
        shown = "-" if mean is None else f"{mean:.1f} ± {std:.1f}"
        quartiles = " / ".join(f"{recall:.2f} ({limit:.2f})" for recall, limit in row["quartiles"])
        met = " / ".join("yes" if row["met"][key] else "no" for key in ("f1", "quartiles", "map", "false_alarms"))
        lines.append(
            f"| {label} | {shown} | {row['f1']:.2f} | {row['false_alarms']:.2f} | {row['map']:.2f} | {quartiles} "
            f"| {row['bound'][0]:.2f} / {row['bound'][1]:.2f} / {row['bound'][2]:.2f} "
            f"| {row['f1_ratio']:.2f} / {row['map_ratio']:.2f} | {met} |"
        )
    return "\n".join(lines)


def map_error_table(rows: List[Tuple[str, Dict[str, Any]]]) -> str:
    """The Markdown table of where G*_t is wrong, per labelled result (``results[label]`` of the
    JSON, with its ``map_errors``), the bound's on the same episodes in brackets."""
    for label, result in rows:
        if "map_errors" not in result or "map_errors" not in result["bound"]:
            raise ValueError(f"{label}: expected map_errors in the JSON (bench_detection_by_change.py after 59aa96e)")
    # the far parts of stale and early, where every row's JSON records them (after map_error_offsets)
    far = ("stale_far", "early_far")
    with_far = all(
        name in errors
        for _, result in rows
        for errors in (result["map_errors"], result["bound"]["map_errors"])
        for name in far
    )
    columns = MAP_ERROR_CLASSES + (far if with_far else ())
    titles = {"stale_far": "stale far: missed", "early_far": "early far: false alarms"}
    lines = [
        "| model | " + " | ".join(f"G* {titles.get(name, name)} (bound's)" for name in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for label, result in rows:
        own, bound = result["map_errors"], result["bound"]["map_errors"]
        cells = " | ".join(f"{own[name]:.3f} ({bound[name]:.3f})" for name in columns)
        lines.append(f"| {label} | {cells} |")
    return "\n".join(lines)


def main(argv: List[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="+", metavar="LABEL=JSON", help="a label and the JSON of one model's measurement")
    parser.add_argument("--held", action="store_true", help="the rows with G*_t held by the JSON's hold margin")
    parser.add_argument("--map-errors", action="store_true", help="also the table of where G*_t is wrong")
    args = parser.parse_args(argv)
    results = []
    for spec in args.rows:
        label, separator, path = spec.partition("=")
        if not separator:
            parser.error(f"rows: expected LABEL=JSON, got {spec!r}")
        results.append((label, _result(pathlib.Path(path), args.held)))
    print(table([(label, goal_row(result)) for label, result in results]))
    if args.map_errors:
        print()
        print(map_error_table(results))


if __name__ == "__main__":
    main(sys.argv[1:])
