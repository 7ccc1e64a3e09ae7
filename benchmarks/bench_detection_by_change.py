"""Which context changes the trajectory posterior detects: recall by the size of the change
(prints; asserts nothing).

    python benchmarks/bench_detection_by_change.py --model secbad_ppo:logs/.../SeCBAD-AntDir-v0.zip \\
        --env SeCBAD-AntDir-v0 --n-episodes 20 --seed 100 --load-kwargs trajectory_hazard:"'constant'"

Each saved SeCBAD-family model runs ``evaluate.py``'s seeded episodes (deterministic actions). Every
effective change point (the latent context moved by more than the env's ``change_spec`` threshold,
around the circle for angles) gets its size, ``max_i |x_c,i - x_c-1,i|``, and whether G*_t of the
trajectory posterior detected it within ``--tolerance`` steps (matched as ``evaluate.py`` matches
them). Printed per model: the recall and mean delay in each quartile of the change sizes, the
overall recall, precision and false alarms per 100 steps, the return and ``evaluate.py``'s detection
metrics (F1, delay, G*_t accuracy on effective changes) of the same episodes, and beside them the same for the
detection bound on the same episodes (``evaluate.py --detection-bound``: the exact filter that knows
the reward function; privileged) with the ratio of the two recalls per quartile. A detector limited
by what the transitions reveal misses the small changes first; the bound shows which ones they do
reveal. ``--hold-margin M`` adds the same for the held G*_t of ``evaluate.py --hold-margin``.

``--bound-likelihood gaussian:STD`` gives the bound a Gaussian reward density of the exact
conditional mean and a constant std in place of the exact density (``gaussian``: of the exact
conditional std; the MuJoCo tasks): what a reward model with the exact mean function and that
precision would detect on the same episodes, beside what the learned likelihood detects.
"""

import argparse
import json
import pathlib
from typing import Any, Dict, List, Optional

import numpy as np
from rl_zoo3.utils import StoreDict  # noqa: E402

from sb3_secbad.cli import evaluate  # noqa: E402
from sb3_secbad.episodes import EPISODE_SETS  # noqa: E402
from sb3_secbad.inference.metrics import (  # noqa: E402
    context_change_size,
    detections_of,
    effective_segmentation,
    episode_detection_counts,
    map_error_summary,
    match_changes,
    pooled_misplacement_margins,
)
from sb3_secbad.inference.traces import EpisodeTrace  # noqa: E402
from sb3_secbad.provenance import code_commit  # noqa: E402


def change_records(episodes: List[EpisodeTrace], change_spec: Dict[str, Any], tolerance: int) -> Dict[str, Any]:
    """The size and detection delay (None: missed) of every effective change of ``episodes`` (of
    their ``map_length``), and the counts of detections and steps."""
    sizes, delays, n_detections, n_steps = [], [], 0, 0
    threshold, period = change_spec.get("threshold", 0.0), change_spec.get("period")
    for episode in episodes:
        latent = episode.latent_context
        starts, _ = effective_segmentation(episode.segment_start, latent, threshold, period)
        changes = np.flatnonzero(starts[1:]) + 1
        map_length = episode.map_length
        detections = detections_of(map_length)
        sizes += context_change_size(latent[changes - 1], latent[changes], period).tolist()
        delays += match_changes(changes, detections, tolerance)
        n_detections += len(detections)
        n_steps += len(map_length)
    return {"sizes": sizes, "delays": delays, "n_detections": n_detections, "n_steps": n_steps}


def by_quartile(records: Dict[str, Any]) -> List[Dict[str, float]]:
    """Recall and mean delay in each quartile of the change sizes (fewer bins where quartiles
    coincide: CheetahDir's changes all have size 2)."""
    sizes, delays = np.array(records["sizes"]), records["delays"]
    found = np.array([delay is not None for delay in delays])
    edges = np.unique(np.quantile(sizes, [0.0, 0.25, 0.5, 0.75, 1.0]))
    if edges.shape[0] == 1:
        edges = np.repeat(edges, 2)
    rows = []
    for index, (low, high) in enumerate(zip(edges[:-1], edges[1:])):
        last = index == edges.shape[0] - 2
        inside = (sizes >= low) & ((sizes <= high) if last else (sizes < high))
        matched = [delays[i] for i in np.flatnonzero(inside & found)]
        rows.append(
            {
                "size_low": float(low),
                "size_high": float(high),
                "n_changes": int(inside.sum()),
                "recall": float(found[inside].mean()) if inside.any() else float("nan"),
                "mean_delay": float(np.mean(matched)) if matched else float("nan"),
            }
        )
    return rows


def summarise(records: Dict[str, Any]) -> Dict[str, Any]:
    """Recall per size quartile and overall, precision and false alarms of one detector."""
    found = sum(delay is not None for delay in records["delays"])
    return {
        "quartiles": by_quartile(records),
        "recall": found / len(records["delays"]),
        "precision": found / records["n_detections"] if records["n_detections"] else 1.0,
        "false_alarms_per_100": 100.0 * (records["n_detections"] - found) / records["n_steps"],
        "n_changes": len(records["delays"]),
    }


def detection_line(detection: Dict[str, Any]) -> str:
    """F1, mean delay, false alarms and G*_t accuracy on effective changes, as ``evaluate.py``'s table."""
    delay = detection["mean_delay_effective"]
    return (
        f"F1 {detection['f1_effective']:.2f}, delay {'-' if delay is None else f'{delay:.2f}'}, "
        f"FA/100 {detection['false_alarms_per_100_effective']:.2f}, G* acc {detection['map_accuracy_effective']:.2f}"
    )


#: the per-episode counts a results JSON keeps (``episodes``), for tests paired by episode
EPISODE_KEYS = ("n_changes", "n_detections", "n_matched", "n_steps", "map_accuracy")


def episode_rows(episodes: List[EpisodeTrace], change_spec: Dict[str, Any], tolerance: int) -> List[Dict[str, float]]:
    """Per episode, the effective detection counts (:data:`EPISODE_KEYS`) of the episodes'
    ``map_length`` and the episode's return: what ``benchmarks/paired_detection_test.py`` pairs."""
    counts = episode_detection_counts(episodes, tolerance, change_spec)
    return [
        {"return": float(episode.reward.sum()), **{key: float(count[key]) for key in EPISODE_KEYS}}
        for episode, count in zip(episodes, counts)
    ]


def scored(episodes: List[EpisodeTrace], change_spec: Dict[str, Any], tolerance: int, estimate: str):
    """:func:`summarise`, ``evaluate.py``'s detection metrics, where G*_t is wrong and the
    per-episode counts of one G*_t of the episodes: ``map_length`` (the model's trajectory
    posterior) or an extra of the traces such as ``bound_map_length`` (the detection bound)."""
    if estimate != "map_length":
        episodes = [episode.with_map_length(episode.extras[estimate]) for episode in episodes]
    result = {
        **summarise(change_records(episodes, change_spec, tolerance)),
        "detection": evaluate.detection_of(episodes, tolerance, change_spec),
        "map_errors": map_error_summary(episodes, tolerance, change_spec),
        "episodes": episode_rows(episodes, change_spec, tolerance),
    }
    posterior = "bound_posterior" if "bound" in estimate else "posterior"
    if all(len(episode.extras.get(posterior, ())) for episode in episodes):
        result["misplacement"] = misplacement_summary(episodes, change_spec, tolerance, posterior)
    return result


def misplacement_summary(
    episodes: List[EpisodeTrace], change_spec: Dict[str, Any], tolerance: int, posterior: str
) -> Dict[str, Any]:
    """How strongly the posterior (the extra ``posterior`` of the traces) prefers the misplaced
    starts of G*_t (:func:`~sb3_secbad.inference.metrics.pooled_misplacement_margins`): their
    count, the quartiles of the finite margins (nats) and the count where the true length had no
    mass."""
    pooled = pooled_misplacement_margins(episodes, tolerance, change_spec, posterior)
    finite = pooled[np.isfinite(pooled)]
    quartiles = np.quantile(finite, [0.25, 0.5, 0.75]).tolist() if len(finite) else [None] * 3
    return {"n_steps": int(len(pooled)), "n_no_mass": int(len(pooled) - len(finite)), "margin_quartiles": quartiles}


def map_error_line(map_errors: Dict[str, float]) -> str:
    """Where G*_t is wrong (:func:`~sb3_secbad.inference.metrics.map_error_counts`): the fraction of
    steps whose start is too early within the tolerance, too early after it, and too recent, the
    last two split by the distance of the placed start
    (:func:`~sb3_secbad.inference.metrics.map_error_offsets`: near within the tolerance, far beyond)."""
    return (
        f"G* wrong: {map_errors['late']:.3f} late, {map_errors['stale']:.3f} stale "
        f"({map_errors['stale_far']:.3f} far: changes missed), {map_errors['early']:.3f} early "
        f"({map_errors['early_far']:.3f} far: false alarms inside a segment)"
    )


def print_summary(name: str, result: Dict[str, Any], bound: Optional[Dict[str, Any]]) -> None:
    print(
        f"{name}: return {result['return_mean']:.1f} +- {result['return_std']:.1f}; {result['n_changes']} effective "
        f"changes, recall {result['recall']:.2f}, precision {result['precision']:.2f}; {detection_line(result['detection'])}"
    )
    print(f"  {map_error_line(result['map_errors'])}")
    misplaced = result.get("misplacement")
    if misplaced and misplaced["n_steps"] > misplaced["n_no_mass"]:
        low, middle, high = misplaced["margin_quartiles"]
        print(
            f"  misplaced starts ({misplaced['n_steps']} early-near steps, {misplaced['n_no_mass']} with no mass on the "
            f"true length): the posterior prefers them by {middle:.2f} nats (median; quartiles {low:.2f}, {high:.2f})"
        )
    if bound is not None:
        reading = bound.get("likelihood", "exact")
        label = "bound" if reading == "exact" else f"bound ({reading} reading)"
        print(
            f"  {label} on the same episodes: recall {bound['recall']:.2f}, precision {bound['precision']:.2f}; "
            f"{detection_line(bound['detection'])}"
        )
        print(f"  bound's {map_error_line(bound['map_errors'])}")
    header = f"  {'change size':>20}{'n':>6}{'recall':>9}{'delay':>8}"
    print(header + (f"{'bound':>9}{'delay':>8}{'ratio':>8}" if bound is not None else ""))
    for index, row in enumerate(result["quartiles"]):
        sizes = f"{row['size_low']:>9.3f} - {row['size_high']:<8.3f}"
        line = f"  {sizes}{row['n_changes']:>6}{row['recall']:>9.2f}{row['mean_delay']:>8.2f}"
        if bound is not None:
            ceiling = bound["quartiles"][index]
            ratio = row["recall"] / ceiling["recall"] if ceiling["recall"] > 0 else float("nan")
            line += f"{ceiling['recall']:>9.2f}{ceiling['mean_delay']:>8.2f}{ratio:>8.2f}"
        print(line)


def measure_model(
    algo: str,
    path: pathlib.Path,
    env_id: str,
    n_episodes: int,
    seed: int,
    tolerance: int,
    load_kwargs: Optional[Dict[str, Any]] = None,
    bound: bool = True,
    bound_hazard: str = "env",
    hold_margin: Optional[float] = None,
    codebook: int = 0,
    fit_noise_scale: bool = False,
    bound_likelihood: str = "exact",
) -> Dict[str, Any]:
    """One saved model on ``evaluate.py``'s seeded episodes: the return, the recalls per change-size
    quartile and the detection metrics, with the bound's on the same episodes (``bound``) and those
    of the held G*_t (``hold_margin``); with ``codebook`` latents, ``evaluate.py --codebook``'s
    (and ``--fit-noise-scale``'s with ``fit_noise_scale``); the bound reads the reward through
    ``bound_likelihood`` (``evaluate.parse_bound_likelihood``)."""
    evaluate.check_codebook_arguments(codebook, fit_noise_scale)
    evaluate.parse_bound_likelihood(bound_likelihood)  # a bad name fails before the model loads
    model, env = evaluate.load_with_env(algo, env_id, path, load_kwargs)
    fitted = evaluate.fit_codebook(model, env, codebook, fit_noise_scale) if codebook else {}
    change_spec = getattr(env.unwrapped.envs[0].unwrapped, "change_spec", None) or {}
    grid, log_prior = evaluate.check_bound_env(env) if bound else (None, None)
    prior = evaluate.bound_hazard(env, bound_hazard) if bound else None
    episodes = []
    for index in range(n_episodes):
        episode = evaluate.run_episode(
            model, env, seed + index, deterministic=True, bound_grid=grid, bound_likelihood=bound_likelihood
        )
        episodes.append(episode)
        if grid is not None:
            evaluate.add_bound_map_length(episodes[-1], log_prior, prior)
    env.close()
    returns = [float(episode.reward.sum()) for episode in episodes]
    result = {
        **scored(episodes, change_spec, tolerance, "map_length"),
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        **fitted,
    }
    if grid is not None:
        result["bound"] = {**scored(episodes, change_spec, tolerance, "bound_map_length"), "likelihood": bound_likelihood}
    if hold_margin is not None:
        for episode in episodes:
            evaluate.add_held_map_length(episode, hold_margin)
        if all("held_map_length" in episode.extras for episode in episodes):  # not for a session source's G*_t
            result["held"] = scored(episodes, change_spec, tolerance, "held_map_length")
        if grid is not None:
            held = scored(episodes, change_spec, tolerance, "held_bound_map_length")
            result["bound"]["held"] = {**held, "likelihood": bound_likelihood}
    return result


def add_measurement_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of :func:`measure_with`: the episodes, the tolerance, the bound and the held G*_t."""
    validation = EPISODE_SETS["validation"]  # the default: settings are chosen on it
    parser.add_argument("--n-episodes", type=int, default=validation.n_episodes)
    parser.add_argument("--seed", type=int, default=validation.seed)
    parser.add_argument("--tolerance", type=int, default=5)
    parser.add_argument(
        "--no-bound", action="store_true", help="skip the detection bound (for envs without a reward likelihood)"
    )
    parser.add_argument("--hold-margin", type=float, help="also the held G*_t of evaluate.py --hold-margin")
    parser.add_argument(
        "--bound-hazard", default="env", choices=evaluate.BOUND_HAZARDS, help="the bound's prior, as evaluate.py's"
    )
    parser.add_argument(
        "--bound-likelihood",
        default="exact",
        help="the bound's reward density: 'exact' (the env's), 'gaussian' (a normal of the exact conditional mean and "
        "std) or 'gaussian:STD' (of the exact mean and a constant STD): how precise a Gaussian reward model must be",
    )
    parser.add_argument("--codebook", type=int, default=0, help="latents of evaluate.py --codebook (0: none)")
    parser.add_argument("--fit-noise-scale", action="store_true", help="evaluate.py --fit-noise-scale (with --codebook)")


def measure_with(args: argparse.Namespace, algo: str, path: pathlib.Path, load_kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """:func:`measure_model` with the options of :func:`add_measurement_arguments` (and ``--env``)."""
    return measure_model(
        algo,
        path,
        args.env,
        args.n_episodes,
        args.seed,
        args.tolerance,
        load_kwargs,
        bound=not args.no_bound,
        bound_hazard=args.bound_hazard,
        hold_margin=args.hold_margin,
        codebook=args.codebook,
        fit_noise_scale=args.fit_noise_scale,
        bound_likelihood=args.bound_likelihood,
    )


def measurement_settings(args: argparse.Namespace) -> Dict[str, Any]:
    """The options of :func:`add_measurement_arguments` that a results JSON records."""
    return {
        "env": args.env,
        "seed": args.seed,
        "n_episodes": args.n_episodes,
        "tolerance": args.tolerance,
        "hold_margin": args.hold_margin,
        "bound_hazard": args.bound_hazard,
        "bound_likelihood": args.bound_likelihood,
        "codebook": args.codebook,
        "fit_noise_scale": args.fit_noise_scale,
    }


def print_results(results: Dict[str, Dict[str, Any]], hold_margin: Optional[float]) -> None:
    """:func:`print_summary` of every model, and of its held G*_t where measured."""
    for name, result in results.items():
        print_summary(name, result, result.get("bound"))
        if "held" in result:
            bound = result.get("bound", {}).get("held")
            print_summary(f"{name}, G* held at {hold_margin} nats", {**result, **result["held"]}, bound)


def plot_recalls(saved: List[Dict[str, Any]], path: str) -> None:
    """Recall within the tolerance per change-size quartile, one panel per saved JSON (an env): a bar
    per model and for the bound on its episodes (and for their held G*_t where measured)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(saved), figsize=(4.2 * len(saved), 3.6), squeeze=False)
    for axis, output in zip(axes[0], saved):
        bars = []
        for name, result in output["results"].items():
            bars.append((name, result["quartiles"]))
            if "held" in result:
                bars.append((f"{name}, held", result["held"]["quartiles"]))
        first_name, first = next(iter(output["results"].items()))
        if "bound" in first:
            bars.append((f"bound on {first_name}'s episodes (privileged)", first["bound"]["quartiles"]))
        labels = [f"{row['size_low']:.2f}-{row['size_high']:.2f}" for row in bars[0][1]]
        width = 0.8 / len(bars)
        for index, (name, rows) in enumerate(bars):
            positions = np.arange(len(rows)) + (index - (len(bars) - 1) / 2) * width
            axis.bar(positions, [row["recall"] for row in rows], width, label=name, color="k" if "bound" in name else None)
        axis.set_xticks(np.arange(len(labels)), labels, fontsize=7)
        axis.set_ylim(0, 1.05)
        count = f"{output['n_episodes']} " if "n_episodes" in output else ""
        axis.set_title(f"{output['env']}, {count}episodes from seed {output['seed']}", fontsize=8)
        axis.set_xlabel("change size (quartile)")
        axis.set_ylabel(f"recall within {output['tolerance']} steps")
        axis.legend(fontsize=6, loc="lower right")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", help="[LABEL=]ALGO:PATH of a SeCBAD-family model (repeatable)")
    parser.add_argument("--env")
    parser.add_argument("--plot", help="draw the recalls per quartile here (PNG)")
    parser.add_argument(
        "--replot", nargs="+", help="draw --plot from these saved --json outputs (one panel each) instead of running"
    )
    add_measurement_arguments(parser)
    parser.add_argument("--load-kwargs", type=str, nargs="+", action=StoreDict, default={}, help="as evaluate.py's")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    if args.replot:
        if not args.plot:
            raise SystemExit("--replot: give --plot PATH for the figure")
        plot_recalls([json.loads(pathlib.Path(path).read_text()) for path in args.replot], args.plot)
        return
    if not args.model or not args.env:
        raise SystemExit("give --model ALGO:PATH (repeatable) and --env ENV, or --replot JSON... --plot PNG")
    commit = code_commit()  # the code that evaluates, at the start
    results = {}
    for item in args.model:
        label, spec = evaluate.split_label(item)
        algo, path = spec.split(":", 1)
        model_path = pathlib.Path(path)
        # the model's path beside its label: paired_detection_test.py pairs episodes only of one model
        results[label or item] = {
            "model": str(model_path.resolve()),
            **measure_with(args, algo, model_path, args.load_kwargs),
        }
    print_results(results, args.hold_margin)
    output = {
        **measurement_settings(args),
        "load_kwargs": args.load_kwargs,
        "commit": commit,
        "results": results,
    }
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(output, indent=2))
    if args.plot:
        plot_recalls([output], args.plot)


if __name__ == "__main__":
    main()
