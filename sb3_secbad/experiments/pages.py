"""The Markdown of the results pages, written from the results :mod:`~sb3_secbad.experiments.aggregate`
computed (what its JSON files hold, each claim resolved to its p-values and verdict).

Nothing here computes a statistic: a page is a list of paragraphs and tables, each table a pandas
DataFrame of formatted cells written with ``DataFrame.to_markdown``. So a page can be rewritten from
its JSON alone, and a change of wording never touches a number.
"""

from typing import Any, Dict, List, Optional, Sequence, Tuple

import pandas as pd

from sb3_secbad.episodes import episode_set_name
from sb3_secbad.experiments import significance
from sb3_secbad.provenance import DIRTY_SUFFIX, is_clean

#: the columns of a claim: P(improvement), the difference of means, the exact p-values, the verdict
CLAIM_COLUMNS = (
    "P(improvement) [95 % CI]",
    "difference of means [95 % CI]",
    "p above (Holm) / p below (Holm)",
    "claim",
)


def markdown_table(rows: Sequence[Sequence[str]], columns: Sequence[str]) -> str:
    """A GitHub Markdown table of already formatted cells (no number is parsed or re-rounded)."""
    frame = pd.DataFrame([list(row) for row in rows], columns=list(columns))
    return frame.to_markdown(index=False, tablefmt="github", disable_numparse=True)


def interval(estimate: Sequence[float]) -> str:
    """``point [low, high]`` of an estimate with its interval, two decimals."""
    point, low, high = estimate
    return f"{point:.2f} [{low:.2f}, {high:.2f}]"


def name(algo: str) -> str:
    return f"`{algo}`"


def claim_cells(entry: Dict[str, Any]) -> List[str]:
    """A resolved claim's cells (:data:`CLAIM_COLUMNS`): the p-values of the claimed and the other
    direction, Holm's in brackets."""
    return [
        interval(entry["estimate"]),
        interval(entry["difference_of_means"]),
        f"{entry['p_greater']:.3f} ({entry['holm_p_greater']:.2f}) / {entry['p_less']:.3f} ({entry['holm_p_less']:.2f})",
        entry["verdict"],
    ]


def claim_text(entry: Optional[Dict[str, Any]]) -> str:
    """A resolved claim in one cell of a grid (``-`` where there is none): P(improvement), the
    difference of means (d), p of the claimed direction (Holm's), verdict."""
    if entry is None:
        return "-"
    return (
        f"{interval(entry['estimate'])} d {entry['difference_of_means'][0]:.3g}"
        f" p {entry['p_greater']:.3f} ({entry['holm_p_greater']:.2f}) {entry['verdict']}"
    )


def claims_table(claims: Dict[str, Dict[str, Any]]) -> str:
    """One row per other algorithm of the claims "the focus above it"."""
    return markdown_table([[name(other), *claim_cells(entry)] for other, entry in claims.items()], ("other", *CLAIM_COLUMNS))


def seeds_note(n_claims: int) -> str:
    """How many claims a page makes and the fewest seeds a side that could decide one."""
    if not n_claims:
        return ""
    return (
        f"This page makes {n_claims} claims. A claim holds where the exact one-sided permutation test of the claimed"
        f" direction gives p < {significance.ALPHA} after Holm's correction over the page's claims, is reversed where"
        " that of the other direction does, and is not resolved otherwise. With this many claims a claim can be"
        f" decided only from {significance.seeds_needed(n_claims)} seeds a side (p of a complete separation:"
        " 1 / C(2n, n))."
    )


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
            set_name = episode_set_name(seed, count)
            seeds = f"seeds {seed}-{seed + count - 1}"
            label = f"{set_name} ({seeds})" if set_name else f"{seeds} (no named set)"
        sets[label] = sets.get(label, 0) + 1
    return "Evaluation episodes: " + ", ".join(f"{label}: {n} runs" for label, n in sorted(sets.items())) + "."


def provenance_lines(summaries: List[Dict[str, Any]]) -> List[str]:
    """The Markdown of a page's provenance: how many runs were trained and evaluated at each
    commit, the runs whose training commit is not known, every run flagged ``-dirty``, and the
    runs another variant lent (``borrowed_from``)."""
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
    borrowed: Dict[str, Dict[str, int]] = {}
    for summary in summaries:
        if summary.get("borrowed_from"):
            algos = borrowed.setdefault(summary["borrowed_from"], {})
            algos[summary["algo"]] = algos.get(summary["algo"], 0) + 1
    for source, algos in sorted(borrowed.items()):
        runs = ", ".join(f"`{algo}` ({n})" for algo, n in sorted(algos.items()))
        lines.append(f"Not retrained for this variant, the runs of variant `{source}`: {runs}.")
    return lines + [""]


def _join(lines: List[str]) -> str:
    return "\n".join(lines) + "\n"


def aggregate_page(
    result: Dict[str, Any],
    focus: str,
    references: Tuple[str, str],
    reps: int,
    curve_episodes: int,
    figures: Sequence[Tuple[str, str]],
    provenance: List[str],
) -> str:
    """The Markdown of one variant's aggregate page.

    :param result: what ``aggregate.json`` holds (claims resolved)
    :param focus: the algorithm the claims are about
    :param references: the algorithms that fix 0 and 1 of the normalised score
    :param reps: the bootstrap's replications
    :param curve_episodes: the episodes of a periodic evaluation during training
    :param figures: ``(alt text, file name)`` of each figure written beside the page
    :param provenance: the page's provenance lines (:func:`provenance_lines`)
    """
    low_reference, high_reference = references
    lines = [
        f"# Aggregate over seeds: variant `{result['variant']}`",
        "",
        "Score of a run: the mean return of its held-out evaluation episodes. Per env, the mean over seeds with a",
        "95 % bootstrap interval, the IQM over seeds, the number of seeds (n) and the training budget",
        f"(env steps); bootstrap with {reps} replications.",
        "",
        seeds_note(result["n_claims"]),
        "",
    ]
    for env_id, algos in sorted(result["per_env"].items()):
        ranked = sorted(algos, key=lambda algo: -algos[algo]["mean"][0])
        rows = [
            [name(algo), str(entry["n_seeds"]), entry["budget"], interval(entry["mean"]), interval(entry["iqm"])]
            for algo, entry in ((algo, algos[algo]) for algo in ranked)
        ]
        lines += [
            f"## {env_id}",
            "",
            markdown_table(rows, ("algorithm", "n", "budget", "mean return [95 % CI]", "IQM [95 % CI]")),
            "",
        ]
        claims = result["per_env_probability_of_improvement"].get(env_id)
        if claims:
            lines += [
                f"`{focus}` above each other algorithm on this env: P(a seed of `{focus}` scores above a seed",
                "of the other) and the difference of the mean returns, each with its 95 % bootstrap interval, and",
                "the exact one-sided permutation (Mann-Whitney) test of each direction, Holm's p in brackets.",
                "",
                claims_table(claims),
                "",
            ]
        if env_id in result["per_env_equal_budget"]:
            lines += _equal_budget_lines(result["per_env_equal_budget"][env_id], focus, curve_episodes)
    if "overall" in result:
        overall = result["overall"]
        rows = [
            [name(algo), str(overall[algo]["n_seeds"]), interval(overall[algo]["iqm"]), interval(overall[algo]["mean"])]
            for algo in sorted(overall, key=lambda algo: -overall[algo]["iqm"][0])
        ]
        lines += [
            f"## Over envs ({', '.join(result['normalised_envs'])})",
            "",
            f"Returns normalised per env between `{low_reference}` (0) and `{high_reference}` (1),",
            "the means over their seeds on that env;",
            "IQM and mean over seeds x envs with 95 % stratified bootstrap intervals (rliable).",
            *_left_out_lines(result),
            "",
            markdown_table(rows, ("algorithm", "seeds", "IQM [95 % CI]", "mean [95 % CI]")),
        ]
        if result["probability_of_improvement"]:
            lines += [
                "",
                f"`{focus}` above the other algorithm on a random env: P(improvement) and the difference of the mean",
                "normalised scores [95 % CI], and the exact stratified permutation test (labels permuted within each",
                "env; the statistic the mean over envs of the share of seed pairs won), Holm's p in brackets:",
                "",
                claims_table(result["probability_of_improvement"]),
            ]
    for alt, file_name in figures:
        lines += ["", f"![{alt}]({file_name})"]
    return _join(lines + [""] + provenance)


def _left_out_lines(result: Dict[str, Any]) -> List[str]:
    """The sentence that names the envs kept out of the over-env aggregate, if any."""
    left_out = result.get("left_out_of_overall")
    if not left_out:
        return []
    return [f"Left out of this aggregate and its claims (their tables above stay): {', '.join(f'`{e}`' for e in left_out)}."]


def _equal_budget_lines(equal: Dict[str, Any], focus: str, curve_episodes: int) -> List[str]:
    """One env's comparison at its shortest budget."""
    algos, claims = equal["algos"], equal["probability_of_improvement"]
    rows = []
    for algo in sorted(algos, key=lambda algo: -algos[algo]["mean"][0]):
        steps = algos[algo]["steps"]
        at = f"{min(steps):,}" if min(steps) == max(steps) else f"{min(steps):,}-{max(steps):,}"
        cells = claim_cells(claims[algo]) if algo in claims else ["-"] * len(CLAIM_COLUMNS)
        rows.append([name(algo), str(algos[algo]["n_seeds"]), at, interval(algos[algo]["mean"]), *cells])
    return [
        f"At the shortest budget, {equal['budget']:,} env steps: each run's last periodic evaluation at or before",
        f"it during training (its learning curve: {curve_episodes} episodes of the training's evaluation env, not",
        "the held-out ones), the mean over seeds with its 95 % bootstrap interval, and the claim",
        f"`{focus}` above it there.",
        "",
        markdown_table(rows, ("algorithm", "n", "evaluated at (steps)", "return [95 % CI]", *CLAIM_COLUMNS)),
        "",
    ]


def trend_page(result: Dict[str, Any], focus: str, references: Tuple[str, str], reps: int, figure: Optional[str]) -> str:
    """The Markdown of a trend page (how each algorithm's score moves along the variants).

    :param result: what ``trend.json`` holds (claims resolved)
    :param focus: the algorithm the claims "above the other" are about
    :param references: the algorithms that fix 0 and 1 of the normalised score
    :param reps: the bootstrap's replications
    :param figure: the file name of the figure written beside the page, if any
    """
    low_reference, high_reference = references
    variants = result["variants"]
    first = variants[0]
    columns = ("algorithm", *(f"`{variant}`" for variant in variants))
    later_columns = ("algorithm", *(f"`{variant}`" for variant in variants[1:]))

    def claims_grid(claims: Dict[str, Dict[str, Any]], shown: Sequence[str], header: Sequence[str]) -> str:
        rows = [[name(algo), *(claim_text(claims[algo].get(variant)) for variant in shown)] for algo in sorted(claims)]
        return markdown_table(rows, header)

    lines = [
        f"# Trend over variants: {', '.join(f'`{v}`' for v in variants)}",
        "",
        "Score of a run: the mean return of its held-out evaluation episodes. Mean over seeds with a 95 %",
        f"bootstrap interval and the number of seeds; bootstrap with {reps} replications. A claim's cell: P(a seed",
        "of the first scores above a seed of the second) [95 % CI], the difference of means (d), the exact one-sided",
        "permutation p of the claimed direction with Holm's in brackets, and the verdict.",
        "",
        seeds_note(result["n_claims"]),
        "",
    ]
    for env_id, per_env in sorted(result["per_env"].items()):
        returns = per_env["returns"]
        rows = [
            [
                name(algo),
                *(
                    f"{interval(returns[algo][v]['mean'])} ({returns[algo][v]['n_seeds']})" if v in returns[algo] else "-"
                    for v in variants
                ),
            ]
            for algo in sorted(returns)
        ]
        lines += [f"## {env_id}", "", "Mean return [95 % CI] (seeds):", "", markdown_table(rows, columns), ""]
        normalised = per_env["normalised"]
        if normalised:
            rows = [
                [name(algo), *(interval(normalised[algo][v]) if v in normalised[algo] else "-" for v in variants)]
                for algo in sorted(normalised)
            ]
            lines += [
                f"Normalised between each variant's own `{low_reference}` (0) and `{high_reference}` (1), mean [95 % CI]:",
                "",
                markdown_table(rows, columns),
                "",
            ]
        if per_env["focus_above"]:
            lines += [f"`{focus}` above the other, claim:", "", claims_grid(per_env["focus_above"], variants, columns), ""]
        lines += [
            f"The same algorithm at the variant above itself at `{first}`, claim",
            "(`reversed`: worse than at the first variant):",
            "",
            claims_grid(per_env["change_from_first"], variants[1:], later_columns),
            "",
        ]
        if "normalised_change_from_first" in per_env:
            lines += [
                f"The same on the normalised scores (each variant's own `{low_reference}` and `{high_reference}`,"
                " which make no claim on their own scale), claim",
                "(`reversed`: worse than at the first variant):",
                "",
                claims_grid(per_env["normalised_change_from_first"], variants[1:], later_columns),
                "",
            ]
    if figure:
        lines += [f"![trend over variants]({figure})", ""]
    return _join(lines)


def comparison_page(rows: Dict[str, Dict[str, Any]], detection_columns: Sequence[Tuple[str, str]]) -> str:
    """The Markdown of ``comparison.md``: mean ± std over seeds per env, variant and algorithm.

    :param rows: what ``comparison.json`` holds, keyed ``env/variant/algo``
    :param detection_columns: ``(key, header)`` of each detection metric shown
    """

    def cell(statistic: Optional[Dict[str, float]]) -> str:
        return "-" if statistic is None else f"{statistic['mean']:.2f} ± {statistic['std']:.2f}"

    table = []
    for key, row in rows.items():
        env_id, variant, algo = key.rsplit("/", 2)
        metrics = ("return_mean",) + tuple(metric for metric, _ in detection_columns)
        table.append([env_id, f"`{variant}`", name(algo), str(row["n_seeds"]), *(cell(row[metric]) for metric in metrics)])
    headers = ("env", "variant", "algorithm", "seeds", "return", *(header for _, header in detection_columns))
    return _join(
        [
            "# Comparison over seeds",
            "",
            "Per env, variant and algorithm: the mean and std over seeds of each run's mean return on its held-out",
            "episodes, and of its detection by the trajectory posterior that `predict` acts on (effective changes,",
            "within 5 steps: F1, mean delay in steps, false alarms per 100 steps, share of steps with the true G).",
            "",
            markdown_table(table, headers),
        ]
    )
