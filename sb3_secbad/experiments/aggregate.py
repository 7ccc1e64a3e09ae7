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
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from sb3_secbad.episodes import episode_set_name
from sb3_secbad.experiments import significance
from sb3_secbad.provenance import DIRTY_SUFFIX, is_clean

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


class Page:
    """The claims one results page makes ("``focus`` above ``other``" per env, over envs, at a
    variant), collected while the page is computed and corrected together with Holm's method
    (:mod:`~sb3_secbad.experiments.significance`) before any verdict is written. Lines of the
    page's Markdown that show a verdict are callables, rendered once the page is corrected."""

    def __init__(self) -> None:
        self.claims: List[significance.Claim] = []
        self.lines: List[Union[str, Callable[[], str]]] = []

    def add(self, x: np.ndarray, y: np.ndarray, reps: int, seed: int, stratified: bool = False) -> Dict[str, Any]:
        """The entry of the claim "x above y" (score matrices ``(n_seeds, n_envs)``): P(improvement)
        and the difference of means with their intervals, and the claim's exact test (one env: the
        Mann-Whitney permutation test; over envs with ``stratified``: the stratified one)."""
        improvement, difference = claim_estimates(x, y, reps, seed)
        if stratified:
            test = significance.stratified_claim([(x[:, env], y[:, env]) for env in range(x.shape[1])])
        else:
            test = significance.claim(x.ravel(), y.ravel())
        self.claims.append(test)
        return {
            "estimate": list(improvement),
            "difference_of_means": list(difference),
            "n_seeds": [int(x.shape[0]), int(y.shape[0])],
            "test": test,
        }

    def correct(self) -> None:
        significance.correct(self.claims)

    def seeds_note(self) -> str:
        """How many claims the page makes and the fewest seeds a side that could decide one."""
        n_claims = len(self.claims)
        if not n_claims:
            return ""
        return (
            f"This page makes {n_claims} claims. A claim holds where the exact one-sided permutation test of the claimed"
            f" direction gives p < {significance.ALPHA} after Holm's correction over the page's claims, is reversed where"
            " that of the other direction does, and is not resolved otherwise. With this many claims a claim can be"
            f" decided only from {significance.seeds_needed(n_claims)} seeds a side (p of a complete separation:"
            " 1 / C(2n, n))."
        )

    def render(self) -> str:
        return "\n".join(line() if callable(line) else line for line in self.lines) + "\n"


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


def _claim_cells(entry: Dict[str, Any]) -> str:
    """A claim's Markdown cells: P(improvement), the difference of means, the p-values (Holm's
    in brackets) of the claimed and the other direction, and the verdict."""
    test = entry["test"]
    return (
        f"{_format(entry['estimate'])} | {_format(entry['difference_of_means'])} | "
        f"{test.p_greater:.3f} ({test.adjusted_greater:.2f}) / {test.p_less:.3f} ({test.adjusted_less:.2f}) | {test.verdict}"
    )


def _claim_text(entry: Dict[str, Any]) -> str:
    """A claim in one cell of a grid: P(improvement), p of the claimed direction (Holm's), verdict."""
    test = entry["test"]
    return (
        f"{_format(entry['estimate'])} d {entry['difference_of_means'][0]:.3g}"
        f" p {test.p_greater:.3f} ({test.adjusted_greater:.2f}) {test.verdict}"
    )


def _claim_row(name: str, entry: Dict[str, Any]) -> Callable[[], str]:
    """A table row of one claim against ``name``, rendered once the page is corrected."""
    return lambda: f"| `{name}` | {_claim_cells(entry)} |"


#: the header of a table of claims
CLAIM_HEADER = "P(improvement) [95 % CI] | difference of means [95 % CI] | p above (Holm) / p below (Holm) | claim"


def _one_env_matrix(seeds: Dict[int, float]) -> np.ndarray:
    """rliable's ``(n_seeds, 1)`` layout of one algorithm's scores on one env."""
    return np.array(list(seeds.values()))[:, None]


def _compare_on_one_env(
    table: Dict[str, Dict[int, float]], reps: int, seed: int, page: Page
) -> Tuple[Dict[str, Dict[str, Tuple[float, float, float]]], Dict[str, Dict[str, Any]]]:
    """One env's ``table[algo][seed]``: every algorithm's IQM and mean with intervals, and the
    claim "``focus`` above other" for every other algorithm (added to ``page``)."""
    matrices = {algo: _one_env_matrix(seeds) for algo, seeds in table.items()}
    estimates = interval_estimates(matrices, reps, seed)
    claims = {}
    if FOCUS in matrices:
        for other in (algo for algo in sorted(matrices) if algo != FOCUS):
            claims[other] = page.add(matrices[FOCUS], matrices[other], reps, seed)
    return estimates, claims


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


def run_commits(summary: Dict[str, Any]) -> Tuple[List[str], str]:
    """The commits a run's model was trained at (empty: not known) and the one it was evaluated at.
    A summary from before ``train_commits`` was recorded that trained in its own call trained at
    that call's ``commit``; one that did not (a model placed in the grid's folders, an
    evaluation-only run) has no known training commit."""
    evaluated = summary.get("evaluate_commit") or summary.get("commit") or "unknown"
    if summary.get("train_commits"):
        return list(summary["train_commits"]), evaluated
    trained_here = (summary.get("wall_time_s") or {}).get("train") is not None
    return ([summary["commit"]] if trained_here and summary.get("commit") else []), evaluated


def episodes_line(summaries: List[Dict[str, Any]]) -> str:
    """Which evaluation episodes the page's numbers come from: the named sets of
    :mod:`sb3_secbad.episodes` (validation, where settings are chosen; test, never used for a
    choice) with their run counts, or the seeds of episodes outside them."""
    sets: Dict[str, int] = {}
    for summary in summaries:
        if summary.get("eval_seed") is None or summary.get("eval_episodes") is None:
            label = "not recorded"
        else:
            seed, count = int(summary["eval_seed"]), int(summary["eval_episodes"])
            name = episode_set_name(seed, count)
            seeds = f"seeds {seed}-{seed + count - 1}"
            label = f"{name} ({seeds})" if name else f"{seeds} (no named set)"
        sets[label] = sets.get(label, 0) + 1
    return "Evaluation episodes: " + ", ".join(f"{label}: {n} runs" for label, n in sorted(sets.items())) + "."


def provenance_lines(summaries: List[Dict[str, Any]]) -> List[str]:
    """The Markdown of a page's provenance: how many runs were trained and evaluated at each
    commit, the runs whose training commit is not known, and every run flagged ``-dirty``."""
    trained: Dict[str, int] = {}
    evaluated: Dict[str, int] = {}
    unknown, dirty = [], []
    for summary in summaries:
        commits, evaluation = run_commits(summary)
        for commit in set(commits):
            trained[commit] = trained.get(commit, 0) + 1
        evaluated[evaluation] = evaluated.get(evaluation, 0) + 1
        if not commits:
            unknown.append(summary["key"])
        if not all(is_clean(commit) for commit in commits + [evaluation]) or summary.get("allow_dirty"):
            dirty.append(summary["key"])

    def counts(table: Dict[str, int]) -> str:
        short = {commit: commit[:7] + (DIRTY_SUFFIX if commit.endswith(DIRTY_SUFFIX) else "") for commit in table}
        return ", ".join(f"`{short[commit]}` ({n})" for commit, n in sorted(table.items()))

    lines = [
        "## Provenance",
        "",
        f"{len(summaries)} runs. Trained at: {counts(trained) or 'none recorded'}; "
        f"evaluated at: {counts(evaluated)} (runs per commit; a run resumed at another commit counts at each).",
        episodes_line(summaries),
    ]
    if unknown:
        lines.append(
            f"Training commit not known ({len(unknown)}: models placed in the grid's folders or evaluated only):"
            f" {', '.join(f'`{key}`' for key in unknown)}."
        )
    if dirty:
        lines.append(f"**At a tree with uncommitted changes** ({len(dirty)}): {', '.join(f'`{key}`' for key in dirty)}.")
    return lines + [""]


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
    page = Page()
    lines = page.lines
    lines += [f"# Aggregate over seeds: variant `{variant}`", ""]
    lines += [
        "Score of a run: the mean return of its held-out evaluation episodes. Per env, the mean over seeds with a",
        "95 % bootstrap interval, the IQM over seeds, the number of seeds (n) and the training budget",
        f"(env steps); bootstrap with {reps} replications.",
        "",
        page.seeds_note,
        "",
    ]
    for env_id, algos in sorted(raw.items()):
        estimates, claims = _compare_on_one_env(algos, reps, seed, page)
        result["per_env"][env_id] = {
            algo: {**estimates[algo], "n_seeds": len(algos[algo]), "budget": budgets[env_id][algo]} for algo in algos
        }
        result["per_env_probability_of_improvement"][env_id] = claims
        lines += [f"## {env_id}", "", "| algorithm | n | budget | mean return [95 % CI] | IQM [95 % CI] |"]
        lines.append("|---|---|---|---|---|")
        for algo in sorted(algos, key=lambda name: -estimates[name]["mean"][0]):
            lines.append(
                f"| `{algo}` | {len(algos[algo])} | {budgets[env_id][algo]} | {_format(estimates[algo]['mean'])} "
                f"| {_format(estimates[algo]['iqm'])} |"
            )
        lines.append("")
        if claims:
            lines += [
                f"`{FOCUS}` above each other algorithm on this env: P(a seed of `{FOCUS}` scores above a seed",
                "of the other) and the difference of the mean returns, each with its 95 % bootstrap interval, and",
                "the exact one-sided permutation (Mann-Whitney) test of each direction, Holm's p in brackets.",
                "",
                f"| other | {CLAIM_HEADER} |",
                "|---|---|---|---|---|",
            ]
            lines += [_claim_row(other, entry) for other, entry in claims.items()]
            lines.append("")
        if env_id in equal_budget:
            lines += _equal_budget_section(env_id, equal_budget[env_id], result, reps, seed, page)
    if normalised:
        envs = sorted(normalised)
        matrices = score_matrices(normalised, envs)
        overall = interval_estimates(matrices, reps, seed)
        result["overall"] = {algo: {**overall[algo], "n_seeds": int(matrices[algo].shape[0])} for algo in matrices}
        claims = {}
        if FOCUS in matrices:
            claims = {
                other: page.add(matrices[FOCUS], matrices[other], reps, seed, stratified=True)
                for other in sorted(matrices)
                if other != FOCUS
            }
        result["probability_of_improvement"] = claims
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
        if claims:
            lines += [
                "",
                f"`{FOCUS}` above the other algorithm on a random env: P(improvement) and the difference of the mean",
                "normalised scores [95 % CI], and the exact stratified permutation test (labels permuted within each",
                "env; the statistic the mean over envs of the share of seed pairs won), Holm's p in brackets:",
                "",
                f"| other | {CLAIM_HEADER} |",
                "|---|---|---|---|---|",
            ]
            lines += [_claim_row(other, entry) for other, entry in claims.items()]
        if plots:
            _plot_profiles(matrices, out / f"{stem}_profiles.png", reps, seed)
            lines += ["", f"![performance profiles]({stem}_profiles.png)"]
    if plots:
        _plot_curves(summaries, variant, out / f"{stem}_curves.png", reps, seed)
        if (out / f"{stem}_curves.png").exists():
            lines += ["", f"![learning curves]({stem}_curves.png)"]
    lines += [""] + provenance_lines([summary for summary in summaries if summary["variant"] == variant])
    page.correct()
    result["n_claims"] = len(page.claims)
    result = resolved(result)
    (out / f"{stem}.md").write_text(page.render())
    (out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _equal_budget_section(
    env_id: str, equal: EqualBudget, result: Dict[str, Any], reps: int, seed: int, page: Page
) -> List[Union[str, Callable[[], str]]]:
    """The Markdown of one env's comparison at its shortest budget; fills ``result["per_env_equal_budget"]``."""
    from sb3_secbad.experiments.runner import CURVE_EPISODES

    table = equal.scores
    estimates, claims = _compare_on_one_env(table, reps, seed, page)
    result["per_env_equal_budget"][env_id] = {
        "budget": equal.budget,
        "algos": {
            algo: {"mean": list(estimates[algo]["mean"]), "n_seeds": len(table[algo]), "steps": equal.steps[algo]}
            for algo in table
        },
        "probability_of_improvement": claims,
    }
    lines: List[Union[str, Callable[[], str]]] = [
        f"At the shortest budget, {equal.budget:,} env steps: each run's last periodic evaluation at or before",
        f"it during training (its learning curve: {CURVE_EPISODES} episodes of the training's evaluation env, not",
        "the held-out ones), the mean over seeds with its 95 % bootstrap interval, and the claim",
        f"`{FOCUS}` above it there.",
        "",
        f"| algorithm | n | evaluated at (steps) | return [95 % CI] | {CLAIM_HEADER} |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for algo in sorted(table, key=lambda name: -estimates[name]["mean"][0]):
        steps = equal.steps[algo]
        at = f"{min(steps):,}" if min(steps) == max(steps) else f"{min(steps):,}-{max(steps):,}"
        head = f"| `{algo}` | {len(table[algo])} | {at} | {_format(estimates[algo]['mean'])} | "
        if algo in claims:
            lines.append(lambda head=head, entry=claims[algo]: head + _claim_cells(entry) + " |")
        else:
            lines.append(head + "- | - | - | - |")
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
    page = Page()
    lines = page.lines
    lines += [
        f"# Trend over variants: {', '.join(f'`{v}`' for v in variants)}",
        "",
        "Score of a run: the mean return of its held-out evaluation episodes. Mean over seeds with a 95 %",
        f"bootstrap interval and the number of seeds; bootstrap with {reps} replications. A claim's cell: P(a seed",
        "of the first scores above a seed of the second) [95 % CI], the difference of means (d), the exact one-sided",
        "permutation p of the claimed direction with Holm's in brackets, and the verdict.",
        "",
        page.seeds_note,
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
            lines += [f"`{FOCUS}` above the other, claim:", "", header, rule]
            for other in (algo for algo in algos if algo != FOCUS):
                entries = {}
                for variant in variants:
                    table = tables[variant].get(env_id, {})
                    if FOCUS in table and other in table:
                        entries[variant] = page.add(_one_env_matrix(table[FOCUS]), _one_env_matrix(table[other]), reps, seed)
                per_env["focus_above"][other] = entries
                lines.append(_grid_row(other, variants, entries))
            lines.append("")
        first = variants[0]
        lines.append(f"The same algorithm at the variant above itself at `{first}`, claim")
        change_lines, per_env["change_from_first"] = _change_from_first(tables, env_id, algos, variants, reps, seed, page)
        lines += change_lines
        if all(env_id in normalised[variant] for variant in variants):
            # the raw return of every algorithm may fall with the variant (shorter segments cost every
            # agent, the oracle too); on the scale of each variant's own references, a fall is the
            # algorithm's own; the references themselves are 0 and 1 on average at every variant by
            # construction, so they make no claim there
            lines.append(
                f"The same on the normalised scores (each variant's own `{LOW_REFERENCE}` and `{HIGH_REFERENCE}`,"
                " which make no claim on their own scale), claim"
            )
            compared = [algo for algo in algos if algo not in (LOW_REFERENCE, HIGH_REFERENCE)]
            change_lines, per_env["normalised_change_from_first"] = _change_from_first(
                normalised, env_id, compared, variants, reps, seed, page
            )
            lines += change_lines
        result["per_env"][env_id] = per_env
    out.mkdir(parents=True, exist_ok=True)
    if plots:
        _plot_trend(result, out / "trend.png")
        lines += ["![trend over variants](trend.png)", ""]
    page.correct()
    result["n_claims"] = len(page.claims)
    result = resolved(result)
    (out / "trend.md").write_text(page.render())
    (out / "trend.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _grid_row(name: str, variants: Sequence[str], entries: Dict[str, Dict[str, Any]]) -> Callable[[], str]:
    """A row of claims over variants (``-`` where a variant has none), rendered once the page is corrected."""

    def render() -> str:
        cells = [_claim_text(entries[variant]) if variant in entries else "-" for variant in variants]
        return f"| `{name}` | " + " | ".join(cells) + " |"

    return render


def _change_from_first(
    tables: Dict[str, Dict[str, Dict[str, Dict[int, float]]]],
    env_id: str,
    algos: Sequence[str],
    variants: Sequence[str],
    reps: int,
    seed: int,
    page: Page,
) -> Tuple[List[Union[str, Callable[[], str]]], Dict[str, Dict[str, Any]]]:
    """Per algorithm and later variant, the claim "its score at the variant is above its score at
    the first" (``reversed``: worse than at the first), added to ``page``, as Markdown lines and
    as entries.

    :param tables: per variant, the scores ``{env: {algo: {seed: score}}}`` (raw or normalised)
    """
    first = variants[0]
    lines: List[Union[str, Callable[[], str]]] = [
        "(`reversed`: worse than at the first variant):",
        "",
        "| algorithm | " + " | ".join(f"`{variant}`" for variant in variants[1:]) + " |",
        "|---" * len(variants) + "|",
    ]
    result: Dict[str, Dict[str, Any]] = {}
    for algo in algos:
        reference = tables[first].get(env_id, {}).get(algo)
        entries = {}
        for variant in variants[1:]:
            seeds = tables[variant].get(env_id, {}).get(algo)
            if reference and seeds:
                entries[variant] = page.add(_one_env_matrix(seeds), _one_env_matrix(reference), reps, seed)
        result[algo] = entries
        lines.append(_grid_row(algo, variants[1:], entries))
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
