"""Aggregate statistics over seeds with rliable: normalised scores, intervals, improvement, profiles.

A run's score is the mean return of its held-out evaluation episodes. On each env (and variant)
the scores are normalised between ``ppo`` (0) and ``oracle_ppo`` (1), the means over their seeds on
that env: 1 is the return of an agent that sees the true context, 0 that of one that ignores it.
Over seeds and envs, rliable gives the IQM and the mean with 95 % stratified bootstrap intervals,
the probability that ``secbad_ppo`` beats each other algorithm on a random env (with its
interval; per env too, on the raw returns, with the verdict it gives on the claim "``secbad_ppo``
is better": holds, reversed or not resolved by these seeds), performance profiles, and learning
curves with intervals (IQM over seeds of the raw periodic evaluation return). Where an env's
runs were trained for different budgets (an algorithm given a stated shorter one), the per-env
comparison is repeated at the shortest budget on the periodic evaluations at that step, so that a
shorter budget is not read as a worse algorithm. Without both reference algorithms on an env the
raw returns are reported and nothing is normalised.
"""

import contextlib
import json
import pathlib
import warnings
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

#: the algorithms that fix 0 and 1 of the normalised score
LOW_REFERENCE, HIGH_REFERENCE = "ppo", "oracle_ppo"
#: the algorithm whose probability of improvement over the others is reported
FOCUS = "secbad_ppo"


def score_table(summaries: List[Dict[str, Any]], variant: str) -> Dict[str, Dict[str, Dict[int, float]]]:
    """``table[env][algo][seed]`` = the run's mean evaluation return, for one variant."""
    table: Dict[str, Dict[str, Dict[int, float]]] = {}
    for summary in summaries:
        if summary["variant"] == variant:
            table.setdefault(summary["env_id"], {}).setdefault(summary["algo"], {})[summary["seed"]] = float(
                summary["evaluation"]["return_mean"]
            )
    return table


def _budget(summary: Dict[str, Any]) -> Optional[float]:
    """A run's training budget in env steps: the grid's, else the zoo entry's as rl-zoo3 saved it."""
    budget = summary.get("n_timesteps") or summary.get("settings", {}).get("n_timesteps")
    return None if budget is None else float(budget)


def budget_table(summaries: List[Dict[str, Any]], variant: str) -> Dict[str, Dict[str, str]]:
    """``table[env][algo]``: the runs' training budgets as text (``zoo`` where none is known)."""
    budgets: Dict[str, Dict[str, set]] = {}
    for summary in summaries:
        if summary["variant"] == variant:
            budget = _budget(summary)
            budgets.setdefault(summary["env_id"], {}).setdefault(summary["algo"], set()).add(
                "zoo" if budget is None else f"{budget:.3g}"
            )
    return {env_id: {algo: ", ".join(sorted(values)) for algo, values in algos.items()} for env_id, algos in budgets.items()}


class EqualBudget(NamedTuple):
    """One env's scores at its shortest budget."""

    #: the shortest training budget among the env's runs (env steps)
    budget: int
    #: ``scores[algo][seed]``: the run's last periodic evaluation return at or before ``budget``
    scores: Dict[str, Dict[int, float]]
    #: ``steps[algo]``: the steps those evaluations were made at, one per seed
    steps: Dict[str, List[int]]


def equal_budget_table(summaries: List[Dict[str, Any]], variant: str) -> Dict[str, EqualBudget]:
    """For each env whose runs were trained for different budgets: each run's last periodic
    evaluation at or before the shortest budget (its learning curve, not its held-out episodes: the
    one score that every run has at that step). A run resumed from a checkpoint before ``train.py``
    kept the evaluation steps of an uninterrupted run may have its last one earlier; ``steps`` says
    where each score came from. Runs without a known budget or a learning curve are left out."""
    runs = [
        summary
        for summary in summaries
        if summary["variant"] == variant and summary["learning_curve"]["timesteps"] and _budget(summary) is not None
    ]
    tables = {}
    for env_id in sorted({run["env_id"] for run in runs}):
        env_runs = [run for run in runs if run["env_id"] == env_id]
        budgets = {_budget(run) for run in env_runs}
        if len(budgets) < 2:
            continue
        shortest = min(budgets)
        scores: Dict[str, Dict[int, float]] = {}
        steps: Dict[str, List[int]] = {}
        for run in env_runs:
            timesteps, returns = run["learning_curve"]["timesteps"], run["learning_curve"]["returns"]
            reached = [index for index, step in enumerate(timesteps) if step <= shortest]
            if reached:
                scores.setdefault(run["algo"], {})[run["seed"]] = float(returns[reached[-1]])
                steps.setdefault(run["algo"], []).append(int(timesteps[reached[-1]]))
        tables[env_id] = EqualBudget(int(shortest), scores, steps)
    return tables


def normalise(table: Dict[str, Dict[str, Dict[int, float]]]) -> Dict[str, Dict[str, Dict[int, float]]]:
    """The scores normalised per env between the mean of ``ppo`` (0) and of ``oracle_ppo`` (1)
    over their seeds; envs without both, or where the two means are equal, are left out."""
    normalised = {}
    for env_id, algos in table.items():
        if LOW_REFERENCE not in algos or HIGH_REFERENCE not in algos:
            continue
        low = float(np.mean(list(algos[LOW_REFERENCE].values())))
        high = float(np.mean(list(algos[HIGH_REFERENCE].values())))
        if high == low:
            continue
        normalised[env_id] = {
            algo: {seed: (score - low) / (high - low) for seed, score in seeds.items()} for algo, seeds in algos.items()
        }
    return normalised


def score_matrices(table: Dict[str, Dict[str, Dict[int, float]]], envs: Sequence[str]) -> Dict[str, np.ndarray]:
    """rliable's layout: per algorithm, a ``(n_seeds, n_envs)`` matrix over ``envs``, with the seeds
    every one of those envs has for it (algorithms missing on an env are left out)."""
    algos = set.intersection(*(set(table[env_id]) for env_id in envs)) if envs else set()
    matrices = {}
    for algo in sorted(algos):
        seeds = sorted(set.intersection(*(set(table[env_id][algo]) for env_id in envs)))
        if seeds:
            matrices[algo] = np.array([[table[env_id][algo][seed] for env_id in envs] for seed in seeds])
    return matrices


@contextlib.contextmanager
def _seeded_global_rng(seed: int):
    """Seed numpy's global RNG for a block and restore its state after. rliable 1.2's stratified
    bootstraps draw their resamples with ``np.random.choice`` in ``update_indices``, not from the
    ``random_state`` they are handed, so without this an aggregate's intervals change from one
    process to the next; restoring the state leaves the caller's global RNG as it was."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def bootstrap_estimates(
    score_dict: Dict[str, Any], func: Callable[..., np.ndarray], reps: int, seed: int
) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
    """rliable's ``get_interval_estimates``, one key at a time, each from the same ``seed``: a
    key's interval depends on its own scores only, not on which other algorithms are in the table
    or their order, and the same scores give the same interval in every process.

    :param score_dict: per key, rliable's score matrix (or a tuple of them for a pairwise metric)
    :param func: the aggregate, as for ``get_interval_estimates``
    :param reps: bootstrap replications
    :param seed: seed of every key's bootstrap
    :return: the point estimates and the 95 % intervals, per key
    """
    from rliable import library as rly

    points, intervals = {}, {}
    for key, scores in score_dict.items():
        with _seeded_global_rng(seed):
            point, interval = rly.get_interval_estimates(
                {key: scores}, func, reps=reps, random_state=np.random.RandomState(seed)
            )
        points[key], intervals[key] = point[key], interval[key]
    return points, intervals


def interval_estimates(
    matrices: Dict[str, np.ndarray], reps: int, seed: int
) -> Dict[str, Dict[str, Tuple[float, float, float]]]:
    """IQM and mean of every algorithm with 95 % stratified bootstrap intervals:
    ``{algo: {"iqm": (point, low, high), "mean": (...)}}``."""
    from rliable import metrics

    def aggregates(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    points, intervals = bootstrap_estimates(matrices, aggregates, reps, seed)
    return {
        algo: {
            name: (float(points[algo][i]), float(intervals[algo][0, i]), float(intervals[algo][1, i]))
            for i, name in enumerate(("iqm", "mean"))
        }
        for algo in matrices
    }


def improvement_probabilities(
    matrices: Dict[str, np.ndarray], reps: int, seed: int, focus: str = FOCUS
) -> Dict[str, Tuple[float, float, float]]:
    """P(``focus`` > other) on a random env with its 95 % interval, for every other algorithm:
    ``{other: (point, low, high)}`` (empty without ``focus``)."""
    from rliable import metrics

    if focus not in matrices:
        return {}
    pairs = {other: (matrices[focus], matrices[other]) for other in matrices if other != focus}
    if not pairs:
        return {}
    points, intervals = bootstrap_estimates(pairs, metrics.probability_of_improvement, reps, seed)
    return {
        other: (float(np.squeeze(points[other])), *(float(np.squeeze(bound)) for bound in intervals[other])) for other in pairs
    }


#: the fewest seeds on each side for a verdict: with fewer, the bootstrap interval of a probability
#: of improvement collapses (one seed each: a single pair, the interval a point)
MIN_SEEDS_FOR_VERDICT = 3


def verdict(probability: Tuple[float, float, float], n_seeds: int = MIN_SEEDS_FOR_VERDICT) -> str:
    """What a probability of improvement with its 95 % interval says about ``focus > other``:
    ``holds`` (the interval above 1/2), ``reversed`` (below 1/2) or ``not resolved`` (it holds 1/2);
    ``too few seeds`` where either side has fewer than :data:`MIN_SEEDS_FOR_VERDICT`.

    :param probability: ``(point, low, high)``
    :param n_seeds: the fewer seeds of the two sides
    """
    if n_seeds < MIN_SEEDS_FOR_VERDICT:
        return "too few seeds"
    _, low, high = probability
    if low > 0.5:
        return "holds"
    if high < 0.5:
        return "reversed"
    return "not resolved"


def _one_env_matrix(seeds: Dict[int, float]) -> np.ndarray:
    """rliable's ``(n_seeds, 1)`` layout of one algorithm's scores on one env."""
    return np.array(list(seeds.values()))[:, None]


def _compare_on_one_env(
    table: Dict[str, Dict[int, float]], reps: int, seed: int
) -> Tuple[Dict[str, Dict[str, Tuple[float, float, float]]], Dict[str, Tuple[float, float, float]], Dict[str, str]]:
    """One env's ``table[algo][seed]``: every algorithm's IQM and mean with intervals, P(``focus`` >
    other) with its interval, and the verdict each gives (counting the seeds of its own pair)."""
    matrices = {algo: _one_env_matrix(seeds) for algo, seeds in table.items()}
    estimates = interval_estimates(matrices, reps, seed)
    improvement = improvement_probabilities(matrices, reps, seed)
    verdicts = {other: verdict(value, min(len(table[FOCUS]), len(table[other]))) for other, value in improvement.items()}
    return estimates, improvement, verdicts


def _format(estimate: Tuple[float, float, float]) -> str:
    point, low, high = estimate
    return f"{point:.2f} [{low:.2f}, {high:.2f}]"


def _plot_profiles(matrices: Dict[str, np.ndarray], path: pathlib.Path, reps: int, seed: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from rliable import library as rly
    from rliable import plot_utils

    taus = np.linspace(min(m.min() for m in matrices.values()) - 0.1, max(m.max() for m in matrices.values()) + 0.1, 81)
    with _seeded_global_rng(seed):
        profiles, cis = rly.create_performance_profile(matrices, taus, reps=reps)
    colors = dict(zip(matrices, plt.get_cmap("tab10").colors))
    figure, axis = plt.subplots(figsize=(7, 4))
    plot_utils.plot_performance_profiles(
        profiles, taus, performance_profile_cis=cis, colors=colors, ax=axis, xlabel="normalised score (tau)"
    )
    axis.legend(handles=[Line2D([0], [0], color=color, label=algo) for algo, color in colors.items()], loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _plot_curves(summaries: List[Dict[str, Any]], variant: str, path: pathlib.Path, reps: int, seed: int) -> None:
    """Per env, the IQM over seeds of the periodic evaluation return against steps, with 95 %
    bootstrap intervals (runs share their evaluation steps; a run's curve is cut to the shortest)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import metrics

    curves: Dict[str, Dict[str, List[Dict[str, List[float]]]]] = {}
    for summary in summaries:
        if summary["variant"] == variant and summary["learning_curve"]["timesteps"]:
            curves.setdefault(summary["env_id"], {}).setdefault(summary["algo"], []).append(summary["learning_curve"])
    if not curves:
        return
    figure, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
    for axis, (env_id, algos) in zip(axes[0], sorted(curves.items())):
        for algo, runs in sorted(algos.items()):
            length = min(len(run["returns"]) for run in runs)
            steps = np.array(runs[0]["timesteps"][:length])
            returns = np.array([run["returns"][:length] for run in runs])  # (n_seeds, n_points)
            point_dict, interval_dict = bootstrap_estimates(
                {algo: returns[:, None, :]},
                lambda scores: np.array([metrics.aggregate_iqm(scores[..., i]) for i in range(scores.shape[-1])]),
                reps,
                seed,
            )
            axis.plot(steps, point_dict[algo], label=f"{algo} ({len(runs)} seeds)")
            axis.fill_between(steps, interval_dict[algo][0], interval_dict[algo][1], alpha=0.2)
        axis.set(title=env_id, xlabel="env steps", ylabel="return (IQM over seeds)")
        axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


#: the evaluation's detection metrics the comparison table reports (effective changes, 5 steps)
DETECTION_COLUMNS = (
    ("f1_effective", "F1 eff"),
    ("mean_delay_effective", "delay"),
    ("false_alarms_per_100_effective", "FA/100"),
    ("map_accuracy_effective", "G* acc"),
)


def comparison(summaries: List[Dict[str, Any]], out: pathlib.Path) -> Dict[str, Any]:
    """Write ``comparison.md`` and ``comparison.json``: per env, variant and algorithm, the mean and
    std over seeds of each run's mean return and, for the SeCBAD family, of its detection metrics
    (the trajectory posterior ``predict`` acts on, effective changes, within 5 steps; a run with no
    detection has no delay and is left out of that column's mean).

    :param summaries: run summaries
    :param out: the folder to write to
    """
    groups: Dict[Tuple[str, str, str], List[Dict[str, Any]]] = {}
    for summary in summaries:
        groups.setdefault((summary["env_id"], summary["variant"], summary["algo"]), []).append(summary["evaluation"])
    rows = {}
    lines = [
        "# Comparison over seeds",
        "",
        "Per env, variant and algorithm: the mean and std over seeds of each run's mean return on its held-out",
        "episodes, and of its detection by the trajectory posterior that `predict` acts on (effective changes,",
        "within 5 steps: F1, mean delay in steps, false alarms per 100 steps, share of steps with the true G).",
        "",
        "| env | variant | algorithm | seeds | return | " + " | ".join(header for _, header in DETECTION_COLUMNS) + " |",
        "|---" * (4 + len(DETECTION_COLUMNS)) + "|---|",
    ]
    for (env_id, variant, algo), evaluations in sorted(groups.items()):
        row: Dict[str, Any] = {"n_seeds": len(evaluations)}
        cells = []
        for key in ("return_mean",) + tuple(key for key, _ in DETECTION_COLUMNS):
            values = np.array([e[key] for e in evaluations if e.get(key) is not None], dtype=float)
            row[key] = None if values.size == 0 else {"mean": float(values.mean()), "std": float(values.std())}
            cells.append("-" if values.size == 0 else f"{values.mean():.2f} ± {values.std():.2f}")
        rows[f"{env_id}/{variant}/{algo}"] = row
        lines.append(f"| {env_id} | `{variant}` | `{algo}` | {len(evaluations)} | " + " | ".join(cells) + " |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.md").write_text("\n".join(lines) + "\n")
    (out / "comparison.json").write_text(json.dumps(rows, indent=1) + "\n")
    return rows


@contextlib.contextmanager
def _quiet_bootstrap():
    """rliable hands arch a RandomState, which arch deprecates with a FutureWarning per call: mute it."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        yield


def aggregate(
    summaries: List[Dict[str, Any]],
    out: pathlib.Path,
    variant: Optional[str] = None,
    reps: int = 2000,
    seed: int = 0,
    plots: bool = True,
) -> Dict[str, Any]:
    """Write ``aggregate.md``, ``aggregate.json`` and the figures of one variant's runs to ``out``.

    :param summaries: run summaries (:func:`~sb3_secbad.experiments.grid.read_summaries`)
    :param out: the folder to write to
    :param variant: the variant (default: the only one, else ``"default"``)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param plots: write the PNG figures
    :return: what ``aggregate.json`` holds
    """
    with _quiet_bootstrap():
        return _aggregate(summaries, pathlib.Path(out), variant, reps, seed, plots)


def _aggregate(
    summaries: List[Dict[str, Any]], out: pathlib.Path, variant: Optional[str], reps: int, seed: int, plots: bool
) -> Dict[str, Any]:
    if not summaries:
        raise ValueError("summaries: expected at least one run summary, got none")
    variants = sorted({summary["variant"] for summary in summaries})
    if variant is None:
        variant = variants[0] if len(variants) == 1 else "default"
    if variant not in variants:
        raise ValueError(f"variant: expected one of {variants}, got {variant!r}")
    out.mkdir(parents=True, exist_ok=True)
    stem = "aggregate" if len(variants) == 1 else f"aggregate_{variant}"
    raw = score_table(summaries, variant)
    budgets = budget_table(summaries, variant)
    normalised = normalise(raw)
    equal_budget = equal_budget_table(summaries, variant)
    result: Dict[str, Any] = {
        "variant": variant,
        "per_env": {},
        "per_env_probability_of_improvement": {},
        "per_env_equal_budget": {},
        "normalised_envs": sorted(normalised),
    }
    lines = [f"# Aggregate over seeds: variant `{variant}`", ""]
    lines += [
        "Score of a run: the mean return of its held-out evaluation episodes. Per env, the mean over seeds with a",
        "95 % bootstrap interval, the IQM over seeds, the number of seeds (n) and the training budget",
        f"(env steps); bootstrap with {reps} replications.",
        "",
    ]
    for env_id, algos in sorted(raw.items()):
        estimates, improvement, verdicts = _compare_on_one_env(algos, reps, seed)
        result["per_env"][env_id] = {
            algo: {**estimates[algo], "n_seeds": len(algos[algo]), "budget": budgets[env_id][algo]} for algo in algos
        }
        result["per_env_probability_of_improvement"][env_id] = {
            other: {"estimate": list(value), "verdict": verdicts[other]} for other, value in improvement.items()
        }
        lines += [f"## {env_id}", "", "| algorithm | n | budget | mean return [95 % CI] | IQM [95 % CI] |"]
        lines.append("|---|---|---|---|---|")
        for algo in sorted(algos, key=lambda name: -estimates[name]["mean"][0]):
            lines.append(
                f"| `{algo}` | {len(algos[algo])} | {budgets[env_id][algo]} | {_format(estimates[algo]['mean'])} "
                f"| {_format(estimates[algo]['iqm'])} |"
            )
        lines.append("")
        if improvement:
            lines += [
                f"`{FOCUS}` above each other algorithm on this env: P(a seed of `{FOCUS}` scores above a seed",
                "of the other) with its 95 % bootstrap interval; the claim holds where the whole interval is",
                "above 1/2, is reversed where it is below, and is not resolved by these seeds otherwise (no verdict",
                f"with fewer than {MIN_SEEDS_FOR_VERDICT} seeds on a side).",
                "",
                "| other | P(improvement) [95 % CI] | claim |",
                "|---|---|---|",
            ]
            lines += [
                f"| `{other}` | {_format(value)} | {result['per_env_probability_of_improvement'][env_id][other]['verdict']} |"
                for other, value in sorted(improvement.items())
            ]
            lines.append("")
        if env_id in equal_budget:
            lines += _equal_budget_section(env_id, equal_budget[env_id], result, reps, seed)
    if normalised:
        envs = sorted(normalised)
        matrices = score_matrices(normalised, envs)
        overall = interval_estimates(matrices, reps, seed)
        improvement = improvement_probabilities(matrices, reps, seed)
        result["overall"] = {algo: {**overall[algo], "n_seeds": int(matrices[algo].shape[0])} for algo in matrices}
        result["probability_of_improvement"] = {other: list(value) for other, value in improvement.items()}
        lines += [
            f"## Over envs ({', '.join(envs)})",
            "",
            f"Returns normalised per env between `{LOW_REFERENCE}` (0) and `{HIGH_REFERENCE}` (1),",
            "the means over their seeds on that env;",
            "IQM and mean over seeds x envs with 95 % stratified bootstrap intervals (rliable).",
            "",
            "| algorithm | seeds | IQM [95 % CI] | mean [95 % CI] |",
            "|---|---|---|---|",
        ]
        for algo in sorted(matrices, key=lambda name: -overall[name]["iqm"][0]):
            lines.append(
                f"| `{algo}` | {matrices[algo].shape[0]} | {_format(overall[algo]['iqm'])} "
                f"| {_format(overall[algo]['mean'])} |"
            )
        if improvement:
            lines += ["", f"Probability that `{FOCUS}` scores above the other algorithm on a random env [95 % CI]:", ""]
            lines += ["| other | P(improvement) | claim |", "|---|---|---|"]
            lines += [
                f"| `{other}` | {_format(value)} | {verdict(value, min(len(matrices[FOCUS]), len(matrices[other])))} |"
                for other, value in sorted(improvement.items())
            ]
        if plots:
            _plot_profiles(matrices, out / f"{stem}_profiles.png", reps, seed)
            lines += ["", f"![performance profiles]({stem}_profiles.png)"]
    if plots:
        _plot_curves(summaries, variant, out / f"{stem}_curves.png", reps, seed)
        if (out / f"{stem}_curves.png").exists():
            lines += ["", f"![learning curves]({stem}_curves.png)"]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _equal_budget_section(env_id: str, equal: EqualBudget, result: Dict[str, Any], reps: int, seed: int) -> List[str]:
    """The Markdown of one env's comparison at its shortest budget; fills ``result["per_env_equal_budget"]``."""
    from sb3_secbad.experiments.runner import CURVE_EPISODES

    table = equal.scores
    estimates, improvement, verdicts = _compare_on_one_env(table, reps, seed)
    result["per_env_equal_budget"][env_id] = {
        "budget": equal.budget,
        "algos": {
            algo: {"mean": list(estimates[algo]["mean"]), "n_seeds": len(table[algo]), "steps": equal.steps[algo]}
            for algo in table
        },
        "probability_of_improvement": {
            other: {"estimate": list(value), "verdict": verdicts[other]} for other, value in improvement.items()
        },
    }
    lines = [
        f"At the shortest budget, {equal.budget:,} env steps: each run's last periodic evaluation at or before",
        f"it during training (its learning curve: {CURVE_EPISODES} episodes of the training's evaluation env, not",
        "the held-out ones), the mean over seeds with its 95 % bootstrap interval, and P(a seed of",
        f"`{FOCUS}` scores above a seed of the other) there.",
        "",
        f"| algorithm | n | evaluated at (steps) | return [95 % CI] | P(`{FOCUS}` above it) [95 % CI] | claim |",
        "|---|---|---|---|---|---|",
    ]
    for algo in sorted(table, key=lambda name: -estimates[name]["mean"][0]):
        steps = equal.steps[algo]
        at = f"{min(steps):,}" if min(steps) == max(steps) else f"{min(steps):,}-{max(steps):,}"
        probability = f"{_format(improvement[algo])} | {verdicts[algo]}" if algo in improvement else "- | -"
        lines.append(f"| `{algo}` | {len(table[algo])} | {at} | {_format(estimates[algo]['mean'])} | {probability} |")
    return lines + [""]


def trend(
    summaries: List[Dict[str, Any]],
    out: pathlib.Path,
    variants: Sequence[str],
    reps: int = 2000,
    seed: int = 0,
    plots: bool = True,
) -> Dict[str, Any]:
    """Write ``trend.md``, ``trend.json`` and ``trend.png``: how each algorithm's score moves along
    an ordered list of variants (segments per episode, a prior, a noise level), per env.

    Per algorithm and variant: the mean return over seeds with its 95 % bootstrap interval (and the
    return normalised between that variant's ``ppo`` and ``oracle_ppo`` where both ran); per
    variant, P(``secbad_ppo`` > each other algorithm); per algorithm, P(its score at a variant >
    its score at the first variant), which tells a degradation (``reversed``) from no detectable
    change (``not resolved``), on the returns and, where every variant has both references, on the
    normalised scores (``normalised_change_from_first``: a fall that the references share, such as
    that of every agent as segments shorten, is not the algorithm's own).

    :param summaries: run summaries
    :param out: the folder to write to
    :param variants: the variants in order (the first is the reference of the change)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param plots: write the PNG figure
    :return: what ``trend.json`` holds
    """
    with _quiet_bootstrap():
        return _trend(summaries, pathlib.Path(out), list(variants), reps, seed, plots)


def _trend(
    summaries: List[Dict[str, Any]], out: pathlib.Path, variants: List[str], reps: int, seed: int, plots: bool
) -> Dict[str, Any]:
    present = sorted({summary["variant"] for summary in summaries})
    missing = [variant for variant in variants if variant not in present]
    if len(variants) < 2 or missing:
        raise ValueError(f"variants: expected two or more of {present}, in order, got {variants} (missing: {missing})")
    tables = {variant: score_table(summaries, variant) for variant in variants}
    normalised = {variant: normalise(table) for variant, table in tables.items()}
    envs = sorted(set.union(*(set(table) for table in tables.values())))
    result: Dict[str, Any] = {"variants": variants, "per_env": {}}
    lines = [
        f"# Trend over variants: {', '.join(f'`{v}`' for v in variants)}",
        "",
        "Score of a run: the mean return of its held-out evaluation episodes. Mean over seeds with a 95 %",
        f"bootstrap interval and the number of seeds; bootstrap with {reps} replications. A claim holds where",
        "the whole interval of its probability is above 1/2, is reversed where it is below, and is not",
        f"resolved by these seeds otherwise (no verdict with fewer than {MIN_SEEDS_FOR_VERDICT} seeds on a side).",
        "",
    ]
    for env_id in envs:
        algos = sorted(set.union(*(set(tables[variant].get(env_id, {})) for variant in variants)))
        per_env: Dict[str, Any] = {"returns": {}, "normalised": {}, "focus_above": {}, "change_from_first": {}}
        header = "| algorithm | " + " | ".join(f"`{variant}`" for variant in variants) + " |"
        rule = "|---" * (len(variants) + 1) + "|"
        lines += [f"## {env_id}", "", "Mean return [95 % CI] (seeds):", "", header, rule]
        for algo in algos:
            cells, entries = [], {}
            for variant in variants:
                seeds = tables[variant].get(env_id, {}).get(algo)
                if not seeds:
                    cells.append("-")
                    continue
                estimate = interval_estimates({algo: _one_env_matrix(seeds)}, reps, seed)[algo]["mean"]
                entries[variant] = {"mean": list(estimate), "n_seeds": len(seeds)}
                cells.append(f"{_format(estimate)} ({len(seeds)})")
            per_env["returns"][algo] = entries
            lines.append(f"| `{algo}` | " + " | ".join(cells) + " |")
        lines.append("")
        if any(env_id in normalised[variant] for variant in variants):
            lines += [
                f"Normalised between each variant's own `{LOW_REFERENCE}` (0) and `{HIGH_REFERENCE}` (1), mean [95 % CI]:",
                "",
                header,
                rule,
            ]
            for algo in algos:
                cells, entries = [], {}
                for variant in variants:
                    seeds = normalised[variant].get(env_id, {}).get(algo)
                    if not seeds:
                        cells.append("-")
                        continue
                    matrix = {algo: _one_env_matrix(seeds)}
                    estimate = interval_estimates(matrix, reps, seed)[algo]["mean"]
                    entries[variant] = list(estimate)
                    cells.append(_format(estimate))
                per_env["normalised"][algo] = entries
                lines.append(f"| `{algo}` | " + " | ".join(cells) + " |")
            lines.append("")
        if FOCUS in algos and len(algos) > 1:
            lines += [f"P(a seed of `{FOCUS}` scores above a seed of the other) [95 % CI], claim:", "", header, rule]
            for other in (algo for algo in algos if algo != FOCUS):
                cells, entries = [], {}
                for variant in variants:
                    table = tables[variant].get(env_id, {})
                    if FOCUS not in table or other not in table:
                        cells.append("-")
                        continue
                    matrices = {algo: _one_env_matrix(table[algo]) for algo in (FOCUS, other)}
                    value = improvement_probabilities(matrices, reps, seed)[other]
                    claim = verdict(value, min(len(table[FOCUS]), len(table[other])))
                    entries[variant] = {"estimate": list(value), "verdict": claim}
                    cells.append(f"{_format(value)} {claim}")
                per_env["focus_above"][other] = entries
                lines.append(f"| `{other}` | " + " | ".join(cells) + " |")
            lines.append("")
        first = variants[0]
        lines.append(f"P(a seed at the variant scores above a seed at `{first}`), same algorithm [95 % CI], claim")
        change_lines, per_env["change_from_first"] = _change_from_first(tables, env_id, algos, variants, reps, seed)
        lines += change_lines
        if all(env_id in normalised[variant] for variant in variants):
            # the raw return of every algorithm may fall with the variant (shorter segments cost every
            # agent, the oracle too); on the scale of each variant's own references, a fall is the
            # algorithm's own
            lines.append(
                f"The same on the normalised scores (each variant's own `{LOW_REFERENCE}` and `{HIGH_REFERENCE}`), claim"
            )
            change_lines, per_env["normalised_change_from_first"] = _change_from_first(
                normalised, env_id, algos, variants, reps, seed
            )
            lines += change_lines
        result["per_env"][env_id] = per_env
    out.mkdir(parents=True, exist_ok=True)
    if plots:
        _plot_trend(result, out / "trend.png")
        lines += ["![trend over variants](trend.png)", ""]
    (out / "trend.md").write_text("\n".join(lines))
    (out / "trend.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _change_from_first(
    tables: Dict[str, Dict[str, Dict[str, Dict[int, float]]]],
    env_id: str,
    algos: Sequence[str],
    variants: Sequence[str],
    reps: int,
    seed: int,
) -> Tuple[List[str], Dict[str, Dict[str, Any]]]:
    """Per algorithm and later variant, P(a seed at the variant scores above a seed at the first)
    with its verdict (``reversed``: worse than at the first), as Markdown lines and as entries.

    :param tables: per variant, the scores ``{env: {algo: {seed: score}}}`` (raw or normalised)
    """
    first = variants[0]
    lines = [
        "(`reversed`: worse than at the first variant):",
        "",
        "| algorithm | " + " | ".join(f"`{variant}`" for variant in variants[1:]) + " |",
        "|---" * len(variants) + "|",
    ]
    result: Dict[str, Dict[str, Any]] = {}
    for algo in algos:
        reference = tables[first].get(env_id, {}).get(algo)
        cells, entries = [], {}
        for variant in variants[1:]:
            seeds = tables[variant].get(env_id, {}).get(algo)
            if not reference or not seeds:
                cells.append("-")
                continue
            matrices = {
                "later": _one_env_matrix(seeds),
                "first": _one_env_matrix(reference),
            }
            value = improvement_probabilities(matrices, reps, seed, focus="later")["first"]
            claim = verdict(value, min(len(seeds), len(reference)))
            entries[variant] = {"estimate": list(value), "verdict": claim}
            cells.append(f"{_format(value)} {claim}")
        result[algo] = entries
        lines.append(f"| `{algo}` | " + " | ".join(cells) + " |")
    lines.append("")
    return lines, result


def _plot_trend(result: Dict[str, Any], path: pathlib.Path) -> None:
    """Per env, each algorithm's mean return with its 95 % interval against the variants, and below
    it the normalised score where every variant of the env has one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = result["variants"]
    envs = sorted(result["per_env"])
    panels = [("returns", "mean return (95 % CI over seeds)")]
    if any(_fully_normalised(result["per_env"][env_id]) for env_id in envs):
        panels.append(("normalised", "normalised score (95 % CI)"))
    figure, axes = plt.subplots(len(panels), len(envs), figsize=(5.5 * len(envs), 3.8 * len(panels)), squeeze=False)
    for row, (key, ylabel) in enumerate(panels):
        for axis, env_id in zip(axes[row], envs):
            per_env = result["per_env"][env_id]
            if key == "normalised" and not _fully_normalised(per_env):
                axis.set_axis_off()
                continue
            for offset, (algo, entries) in enumerate(sorted(per_env[key].items())):
                # returns hold {"mean": estimate, "n_seeds": n}, normalised scores the estimate itself
                estimates = {variant: entry["mean"] if key == "returns" else entry for variant, entry in entries.items()}
                shown = [(index, estimates[variant]) for index, variant in enumerate(variants) if variant in estimates]
                if not shown:
                    continue
                x = np.array([index for index, _ in shown]) + 0.04 * (offset - 2)
                point, low, high = (np.array([estimate[i] for _, estimate in shown]) for i in range(3))
                axis.errorbar(x, point, yerr=[point - low, high - point], marker="o", capsize=3, label=algo)
            axis.set_xticks(range(len(variants)), variants)
            axis.set(title=env_id, xlabel="variant", ylabel=ylabel)
            axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _fully_normalised(per_env: Dict[str, Any]) -> bool:
    """Whether every algorithm of the env has a normalised score at every variant it ran at."""
    normalised = per_env["normalised"]
    return bool(normalised) and all(set(normalised[algo]) == set(per_env["returns"][algo]) for algo in normalised)
