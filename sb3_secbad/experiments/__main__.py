"""Run an experiment grid on Ray, or aggregate its results with rliable.

    python -m sb3_secbad.experiments run docs/results/grids/main.yml            # local Ray, all cores
    python -m sb3_secbad.experiments run grids/prior.yml grids/noise.yml         # several grids, in order
    python -m sb3_secbad.experiments run GRID.yml --address auto                # a running Ray cluster
    python -m sb3_secbad.experiments run GRID.yml --dry-run                     # list the runs
    python -m sb3_secbad.experiments run GRID.yml --algos ppo oracle_ppo        # part of a grid
    python -m sb3_secbad.experiments run GRID.yml --variants unit --envs SeCBAD-RTC-v0
    python -m sb3_secbad.experiments aggregate docs/results/main/runs --out docs/results/main
    python -m sb3_secbad.experiments aggregate docs/results/segments/runs --out docs/results/segments \
        --trend mean200 mean80 mean40 mean20    # also how each algorithm moves along the variants
    python -m sb3_secbad.experiments aggregate docs/results/main/runs --out OUT \
        --leave-out SeCBAD-CheetahVel-v0        # a task kept out of the over-env aggregate
    python -m sb3_secbad.experiments aggregate docs/results/rtc_test/runs --out OUT \
        --variant student_t --others-from default   # references not retrained for the variant

Run from the checkout (the folder with ``train.py``); finished runs (their summary exists) are
skipped, so a grid resumes where it stopped, on this machine or another one.
"""

import argparse
import pathlib
import sys
from typing import List, Optional

from sb3_secbad.experiments.grid import RunSpec, check_runs, load_grid, read_summaries


def remaining_time(runs: List[RunSpec], root: pathlib.Path) -> str:
    """A line on what is left of ``runs``: how many are finished, and the training time of the
    others, estimated from the finished ones of the same algorithm, env and budget (their
    ``wall_time_s.train_total``, else ``train``); evaluation-only runs take seconds."""
    import json

    seconds: dict = {}
    for run in runs:
        path = run.summary_path(root)
        if path.exists():
            wall = json.loads(path.read_text()).get("wall_time_s", {})
            measured = wall.get("train_total") or wall.get("train")
            if measured:
                seconds.setdefault((run.algo, run.env_id, run.n_timesteps), []).append(measured)
    pending = [run for run in runs if not run.summary_path(root).exists()]
    training = [run for run in pending if run.model_from is None]
    known = [
        seconds[(run.algo, run.env_id, run.n_timesteps)]
        for run in training
        if (run.algo, run.env_id, run.n_timesteps) in seconds
    ]
    total = sum(sum(times) / len(times) for times in known)
    return (
        f"{len(runs) - len(pending)} finished, {len(pending)} to run ({len(training)} train); "
        f"{len(known)} of those have a finished run of the same algorithm, env and budget: "
        f"about {total / 3600:.1f} h of one core for them"
    )


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_secbad.experiments", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="train and evaluate every unfinished run of a grid")
    run.add_argument("grids", nargs="+", type=pathlib.Path, help="grid YAML files (their runs in this order)")
    run.add_argument("--address", help="join this running Ray cluster (e.g. auto, or HEAD:6379) instead of a local one")
    run.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance (default: all); one run per CPU")
    run.add_argument("--dry-run", action="store_true", help="list the runs and whether each is finished, run nothing")
    run.add_argument("--algos", nargs="+", help="only the runs of these algorithms (the others stay to run)")
    run.add_argument("--envs", nargs="+", help="only the runs on these envs")
    run.add_argument("--variants", nargs="+", help="only the runs of these variants")
    run.add_argument(
        "--allow-dirty",
        action="store_true",
        help="run from a checkout with uncommitted changes to tracked files (recorded in each summary, flagged on the pages)",
    )
    summary = commands.add_parser("aggregate", help="rliable statistics of a results folder")
    summary.add_argument("results", type=pathlib.Path, help="the folder of run summaries")
    summary.add_argument("--out", type=pathlib.Path, required=True, help="where aggregate.md/.json and the figures go")
    summary.add_argument("--variant", help="the variant to aggregate (default: each, and a comparison table of all)")
    summary.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    summary.add_argument(
        "--leave-out",
        nargs="+",
        default=[],
        metavar="ENV",
        help="env ids kept out of the over-env aggregate and its claims (their per-env tables stay)",
    )
    summary.add_argument(
        "--others-from",
        metavar="VARIANT",
        help="with --variant: the algorithms that variant did not run come from this variant's runs (same episodes)",
    )
    summary.add_argument(
        "--trend",
        nargs="+",
        metavar="VARIANT",
        help="variants in order: also write trend.md/.json/.png (the first is the reference)",
    )
    args = parser.parse_args(argv)

    from sb3_secbad.experiments.runner import find_checkout, run_grid
    from sb3_secbad.provenance import SOURCE_ROOT, code_commit, is_clean

    try:
        if args.command == "aggregate":
            from sb3_secbad.experiments.aggregate import aggregate, comparison, trend

            summaries = read_summaries(args.results)
            variants = [args.variant] if args.variant else sorted({summary["variant"] for summary in summaries})
            if args.others_from and not args.variant:
                raise ValueError("--others-from: expected --variant too (the variant whose missing algorithms it fills)")
            for variant in variants:
                aggregate(
                    summaries,
                    args.out,
                    variant=variant,
                    reps=args.reps,
                    leave_out=args.leave_out,
                    others_from=args.others_from,
                )
            comparison(summaries, args.out)
            if args.trend:
                trend(summaries, args.out, args.trend, reps=args.reps)
            print(f"wrote {args.out}")
            return 0
        root = find_checkout()
        runs = [run for grid in args.grids for run in load_grid(grid)]
        check_runs(runs)
        fields = {"algos": "algo", "envs": "env_id", "variants": "variant"}
        for option, field in fields.items():
            chosen = getattr(args, option)
            present = {getattr(run, field) for run in runs}
            if chosen and set(chosen) - present:
                raise ValueError(f"--{option}: expected some of {sorted(present)}, got {sorted(set(chosen) - present)}")
        runs = [
            run
            for run in runs
            if all(
                not getattr(args, option) or getattr(run, field) in getattr(args, option) for option, field in fields.items()
            )
        ]
        if args.dry_run:
            for spec in runs:
                print(f"{'finished' if spec.summary_path(root).exists() else 'to run':<10}{spec.key}")
            print(remaining_time(runs, root))
            return 0
        commit = code_commit()
        if not is_clean(commit) and not args.allow_dirty:
            raise ValueError(f"the code runs at {commit} ({SOURCE_ROOT}): commit its changes first, or pass --allow-dirty")
        report = run_grid(runs, root, address=args.address, num_cpus=args.num_cpus, allow_dirty=args.allow_dirty)
    except ValueError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    print(
        f"{len(report['finished'])} finished, {len(report['skipped'])} skipped (already done), {len(report['failed'])} failed"
    )
    for key in report["failed"]:
        print(f"failed: {key}")
    return 1 if report["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
