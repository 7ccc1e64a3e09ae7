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

This module computes; :mod:`~sb3_secbad.experiments.pages` writes the Markdown from what it
computed (the JSON beside each page), once every claim of the page is corrected.
"""

import contextlib
import json
import pathlib
import warnings
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from sb3_secbad.experiments import pages, significance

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


def claim_estimates(
    x: np.ndarray, y: np.ndarray, reps: int, seed: int
) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
    """P(x > y) on a random env and the mean of ``x`` minus the mean of ``y`` (rliable score
    matrices, ``(n_seeds, n_envs)``), each with its 95 % interval, from one stratified bootstrap
    (each side resampled on its own, per env): ``((point, low, high), (point, low, high))``."""
    from rliable import metrics

    def estimates(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([metrics.probability_of_improvement(a, b), np.mean(a) - np.mean(b)])

    points, intervals = bootstrap_estimates({"claim": (x, y)}, estimates, reps, seed)
    point, (low, high) = points["claim"], intervals["claim"]
    improvement = (float(point[0]), float(low[0]), float(high[0]))
    difference = (float(point[1]), float(low[1]), float(high[1]))
    return improvement, difference


class Claims:
    """The claims one results page makes ("``focus`` above ``other``" per env, over envs, at a
    variant), collected while the page's statistics are computed and corrected together with
    Holm's method (:mod:`~sb3_secbad.experiments.significance`) before any verdict is read."""

    def __init__(self) -> None:
        self.tests: List[significance.Claim] = []

    def __len__(self) -> int:
        return len(self.tests)

    def add(self, x: np.ndarray, y: np.ndarray, reps: int, seed: int, stratified: bool = False) -> Dict[str, Any]:
        """The entry of the claim "x above y" (score matrices ``(n_seeds, n_envs)``): P(improvement)
        and the difference of means with their intervals, and the claim's exact test (one env: the
        Mann-Whitney permutation test; over envs with ``stratified``: the stratified one)."""
        improvement, difference = claim_estimates(x, y, reps, seed)
        if stratified:
            test = significance.stratified_claim([(x[:, env], y[:, env]) for env in range(x.shape[1])])
        else:
            test = significance.claim(x.ravel(), y.ravel())
        self.tests.append(test)
        return {
            "estimate": list(improvement),
            "difference_of_means": list(difference),
            "n_seeds": [int(x.shape[0]), int(y.shape[0])],
            "test": test,
        }

    def correct(self) -> None:
        significance.correct(self.tests)


def resolved(result: Any) -> Any:
    """``result`` with each claim's test replaced by its p-values and verdict (for the JSON)."""
    if isinstance(result, dict):
        entry = {key: resolved(value) for key, value in result.items() if key != "test"}
        if isinstance(result.get("test"), significance.Claim):
            entry.update(result["test"].as_dict(), verdict=result["test"].verdict)
        return entry
    if isinstance(result, list):
        return [resolved(value) for value in result]
    return result


def _one_env_matrix(seeds: Dict[int, float]) -> np.ndarray:
    """rliable's ``(n_seeds, 1)`` layout of one algorithm's scores on one env."""
    return np.array(list(seeds.values()))[:, None]


def _compare_on_one_env(
    table: Dict[str, Dict[int, float]], reps: int, seed: int, claims_made: Claims
) -> Tuple[Dict[str, Dict[str, Tuple[float, float, float]]], Dict[str, Dict[str, Any]]]:
    """One env's ``table[algo][seed]``: every algorithm's IQM and mean with intervals, and the
    claim "``focus`` above other" for every other algorithm (added to ``claims_made``)."""
    matrices = {algo: _one_env_matrix(seeds) for algo, seeds in table.items()}
    estimates = interval_estimates(matrices, reps, seed)
    claims = {}
    if FOCUS in matrices:
        for other in (algo for algo in sorted(matrices) if algo != FOCUS):
            claims[other] = claims_made.add(matrices[FOCUS], matrices[other], reps, seed)
    return estimates, claims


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
    bootstrap intervals (runs share their evaluation steps; a run's curve is cut to the shortest),
    drawn by rliable's ``plot_sample_efficiency_curve`` (one call per algorithm: their evaluation
    steps differ where a budget does)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import metrics, plot_utils

    curves: Dict[str, Dict[str, List[Dict[str, List[float]]]]] = {}
    for summary in summaries:
        if summary["variant"] == variant and summary["learning_curve"]["timesteps"]:
            curves.setdefault(summary["env_id"], {}).setdefault(summary["algo"], []).append(summary["learning_curve"])
    if not curves:
        return
    figure, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
    names = sorted({algo for algos in curves.values() for algo in algos})
    colors = dict(zip(names, plt.get_cmap("tab10").colors))  # an algorithm keeps its colour on every env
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
            label = f"{algo} ({len(runs)} seeds)"
            plot_utils.plot_sample_efficiency_curve(
                steps,
                {label: point_dict[algo]},
                {label: interval_dict[algo]},
                algorithms=[label],
                colors={label: colors[algo]},
                xlabel="env steps",
                ylabel="return (IQM over seeds)",
                ax=axis,
                labelsize="small",
                ticklabelsize="small",
                marker="",
                linewidth=1.5,
            )
        axis.set_title(env_id)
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
    for (env_id, variant, algo), evaluations in sorted(groups.items()):
        row: Dict[str, Any] = {"n_seeds": len(evaluations)}
        for key in ("return_mean",) + tuple(key for key, _ in DETECTION_COLUMNS):
            values = np.array([e[key] for e in evaluations if e.get(key) is not None], dtype=float)
            row[key] = None if values.size == 0 else {"mean": float(values.mean()), "std": float(values.std())}
        rows[f"{env_id}/{variant}/{algo}"] = row
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.md").write_text(pages.comparison_page(rows, DETECTION_COLUMNS))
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
    leave_out: Sequence[str] = (),
    others_from: Optional[str] = None,
) -> Dict[str, Any]:
    """Write ``aggregate.md``, ``aggregate.json`` and the figures of one variant's runs to ``out``.

    :param summaries: run summaries (:func:`~sb3_secbad.experiments.grid.read_summaries`)
    :param out: the folder to write to
    :param variant: the variant (default: the only one, else ``"default"``)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param plots: write the PNG figures
    :param leave_out: env ids kept out of the over-env aggregate and its claims (a task that no
        algorithm learns at the budget, whose normalised scores carry no information); their
        per-env tables and claims stay
    :param others_from: another variant whose runs stand in for the algorithms that ``variant``
        did not run on an env (a variant that retrains only the algorithms whose settings it
        changes: its references are the other variant's runs, not retrained;
        :func:`with_others_from`)
    :return: what ``aggregate.json`` holds
    """
    with _quiet_bootstrap():
        return _aggregate(summaries, pathlib.Path(out), variant, reps, seed, plots, tuple(leave_out), others_from)


#: the fields of a summary that fix what its evaluation return measures
EVALUATION_FIELDS = ("env_kwargs", "eval_env_kwargs", "eval_seed", "eval_episodes")


def with_others_from(summaries: List[Dict[str, Any]], variant: str, others_from: str) -> List[Dict[str, Any]]:
    """``summaries`` with copies of ``others_from``'s runs of each algorithm that ``variant`` has no
    run of on that env, relabelled as ``variant``'s (their ``key`` and a ``borrowed_from`` field
    keep where they come from). Every borrowed run must have been evaluated as ``variant``'s runs
    of that env were (:data:`EVALUATION_FIELDS`): else the returns would not compare, a ValueError.

    :param summaries: run summaries of both variants (and any others)
    :param variant: the variant aggregated
    :param others_from: the variant whose runs fill in
    """
    variants = sorted({summary["variant"] for summary in summaries})
    if others_from not in variants or others_from == variant:
        raise ValueError(f"others_from: expected a variant other than {variant!r} of {variants}, got {others_from!r}")
    own: Dict[str, Dict[str, List[Dict[str, Any]]]] = {}
    for summary in summaries:
        if summary["variant"] == variant:
            own.setdefault(summary["env_id"], {}).setdefault(summary["algo"], []).append(summary)
    borrowed = []
    for summary in summaries:
        env_runs = own.get(summary["env_id"])
        if summary["variant"] != others_from or env_runs is None or summary["algo"] in env_runs:
            continue
        reference = next(iter(env_runs.values()))[0]
        differing = [field for field in EVALUATION_FIELDS if summary.get(field) != reference.get(field)]
        if differing:
            raise ValueError(
                f"others_from: {summary['key']} was evaluated unlike {reference['key']} "
                f"({', '.join(f'{field}: {summary.get(field)!r} against {reference.get(field)!r}' for field in differing)})"
            )
        borrowed.append({**summary, "variant": variant, "borrowed_from": others_from})
    return list(summaries) + borrowed


def _aggregate(
    summaries: List[Dict[str, Any]],
    out: pathlib.Path,
    variant: Optional[str],
    reps: int,
    seed: int,
    plots: bool,
    leave_out: Tuple[str, ...],
    others_from: Optional[str] = None,
) -> Dict[str, Any]:
    if not summaries:
        raise ValueError("summaries: expected at least one run summary, got none")
    variants = sorted({summary["variant"] for summary in summaries})
    if variant is None:
        variant = variants[0] if len(variants) == 1 else "default"
    if variant not in variants:
        raise ValueError(f"variant: expected one of {variants}, got {variant!r}")
    if others_from is not None:
        summaries = with_others_from(summaries, variant, others_from)
    out.mkdir(parents=True, exist_ok=True)
    stem = "aggregate" if len(variants) == 1 else f"aggregate_{variant}"
    raw = score_table(summaries, variant)
    unknown = [env_id for env_id in leave_out if env_id not in raw]
    if unknown:
        raise ValueError(f"leave_out: expected env ids of the variant's runs ({sorted(raw)}), got {unknown}")
    budgets = budget_table(summaries, variant)
    normalised = {env_id: table for env_id, table in normalise(raw).items() if env_id not in leave_out}
    equal_budget = equal_budget_table(summaries, variant)
    result: Dict[str, Any] = {
        "variant": variant,
        "per_env": {},
        "per_env_probability_of_improvement": {},
        "per_env_equal_budget": {},
        "normalised_envs": sorted(normalised),
    }
    if leave_out:
        result["left_out_of_overall"] = sorted(leave_out)
    claims_made = Claims()
    for env_id, algos in sorted(raw.items()):
        estimates, claims = _compare_on_one_env(algos, reps, seed, claims_made)
        result["per_env"][env_id] = {
            algo: {**estimates[algo], "n_seeds": len(algos[algo]), "budget": budgets[env_id][algo]} for algo in algos
        }
        result["per_env_probability_of_improvement"][env_id] = claims
        if env_id in equal_budget:
            result["per_env_equal_budget"][env_id] = _at_equal_budget(equal_budget[env_id], reps, seed, claims_made)
    figures = []
    if normalised:
        envs = sorted(normalised)
        matrices = score_matrices(normalised, envs)
        overall = interval_estimates(matrices, reps, seed)
        result["overall"] = {algo: {**overall[algo], "n_seeds": int(matrices[algo].shape[0])} for algo in matrices}
        claims = {}
        if FOCUS in matrices:
            claims = {
                other: claims_made.add(matrices[FOCUS], matrices[other], reps, seed, stratified=True)
                for other in sorted(matrices)
                if other != FOCUS
            }
        result["probability_of_improvement"] = claims
        if plots:
            _plot_profiles(matrices, out / f"{stem}_profiles.png", reps, seed)
            figures.append(("performance profiles", f"{stem}_profiles.png"))
    if plots:
        _plot_curves(summaries, variant, out / f"{stem}_curves.png", reps, seed)
        if (out / f"{stem}_curves.png").exists():
            figures.append(("learning curves", f"{stem}_curves.png"))
    claims_made.correct()
    result["n_claims"] = len(claims_made)
    result = resolved(result)
    from sb3_secbad.experiments.runner import CURVE_EPISODES

    provenance = pages.provenance_lines([summary for summary in summaries if summary["variant"] == variant])
    page = pages.aggregate_page(result, FOCUS, (LOW_REFERENCE, HIGH_REFERENCE), reps, CURVE_EPISODES, figures, provenance)
    (out / f"{stem}.md").write_text(page)
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _at_equal_budget(equal: EqualBudget, reps: int, seed: int, claims_made: Claims) -> Dict[str, Any]:
    """One env's comparison at its shortest budget: each algorithm's mean with its interval, the
    steps its scores come from, and the claims of the focus above the others there."""
    table = equal.scores
    estimates, claims = _compare_on_one_env(table, reps, seed, claims_made)
    return {
        "budget": equal.budget,
        "algos": {
            algo: {"mean": list(estimates[algo]["mean"]), "n_seeds": len(table[algo]), "steps": equal.steps[algo]}
            for algo in table
        },
        "probability_of_improvement": claims,
    }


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
    claims_made = Claims()
    for env_id in envs:
        algos = sorted(set.union(*(set(tables[variant].get(env_id, {})) for variant in variants)))
        per_env: Dict[str, Any] = {"returns": {}, "normalised": {}, "focus_above": {}, "change_from_first": {}}
        for algo in algos:
            entries = {}
            for variant in variants:
                seeds = tables[variant].get(env_id, {}).get(algo)
                if seeds:
                    estimate = interval_estimates({algo: _one_env_matrix(seeds)}, reps, seed)[algo]["mean"]
                    entries[variant] = {"mean": list(estimate), "n_seeds": len(seeds)}
            per_env["returns"][algo] = entries
        if any(env_id in normalised[variant] for variant in variants):
            for algo in algos:
                entries = {}
                for variant in variants:
                    seeds = normalised[variant].get(env_id, {}).get(algo)
                    if seeds:
                        entries[variant] = list(interval_estimates({algo: _one_env_matrix(seeds)}, reps, seed)[algo]["mean"])
                per_env["normalised"][algo] = entries
        if FOCUS in algos and len(algos) > 1:
            for other in (algo for algo in algos if algo != FOCUS):
                entries = {}
                for variant in variants:
                    table = tables[variant].get(env_id, {})
                    if FOCUS in table and other in table:
                        entries[variant] = claims_made.add(
                            _one_env_matrix(table[FOCUS]), _one_env_matrix(table[other]), reps, seed
                        )
                per_env["focus_above"][other] = entries
        per_env["change_from_first"] = _change_from_first(tables, env_id, algos, variants, reps, seed, claims_made)
        if all(env_id in normalised[variant] for variant in variants):
            # the raw return of every algorithm may fall with the variant (shorter segments cost every
            # agent, the oracle too); on the scale of each variant's own references, a fall is the
            # algorithm's own; the references themselves are 0 and 1 on average at every variant by
            # construction, so they make no claim there
            compared = [algo for algo in algos if algo not in (LOW_REFERENCE, HIGH_REFERENCE)]
            per_env["normalised_change_from_first"] = _change_from_first(
                normalised, env_id, compared, variants, reps, seed, claims_made
            )
        result["per_env"][env_id] = per_env
    out.mkdir(parents=True, exist_ok=True)
    if plots:
        _plot_trend(result, out / "trend.png")
    claims_made.correct()
    result["n_claims"] = len(claims_made)
    result = resolved(result)
    page = pages.trend_page(result, FOCUS, (LOW_REFERENCE, HIGH_REFERENCE), reps, "trend.png" if plots else None)
    (out / "trend.md").write_text(page)
    (out / "trend.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _change_from_first(
    tables: Dict[str, Dict[str, Dict[str, Dict[int, float]]]],
    env_id: str,
    algos: Sequence[str],
    variants: Sequence[str],
    reps: int,
    seed: int,
    claims_made: Claims,
) -> Dict[str, Dict[str, Any]]:
    """Per algorithm and later variant, the claim "its score at the variant is above its score at
    the first" (``reversed``: worse than at the first), added to ``claims_made``.

    :param tables: per variant, the scores ``{env: {algo: {seed: score}}}`` (raw or normalised)
    """
    first = variants[0]
    result: Dict[str, Dict[str, Any]] = {}
    for algo in algos:
        reference = tables[first].get(env_id, {}).get(algo)
        entries = {}
        for variant in variants[1:]:
            seeds = tables[variant].get(env_id, {}).get(algo)
            if reference and seeds:
                entries[variant] = claims_made.add(_one_env_matrix(seeds), _one_env_matrix(reference), reps, seed)
        result[algo] = entries
    return result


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
