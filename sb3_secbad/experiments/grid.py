"""Experiment grids: a YAML declaration expanded into runs, and the summary each run leaves.

A grid file declares algorithms x envs x seeds x named variants; budgets and every other setting
come from ``zoo_configs/`` (what ``train.py`` uses), a variant overrides env kwargs or
hyperparameters by name::

    name: segments                       # the grid's name (folder names)
    algos: [secbad_ppo, varibad_ppo]
    envs: [SeCBAD-CheetahDir-v0]
    seeds: [0, 1, 2]
    n_timesteps: 1000000                 # optional: else the zoo entry's budget
    budgets: {recurrent_ppo: 200000}     # optional: per-algorithm budgets (a stated shorter one)
    eval_episodes: 20                    # held-out seeded episodes, deterministic actions
    eval_seed: 100                       # episode i has seed eval_seed + i
    # or instead of those two: episodes: test   (a named set of sb3_secbad.episodes: validation, test)
    eval_freq: 50000                     # rl-zoo3's periodic evaluation (the learning curve)
    checkpoint_freq: 50000               # steps between resumable checkpoints (a killed run goes on)
    results: docs/results/segments/runs  # summaries (committed)
    logs: logs/grid/segments             # models and logs (not committed)
    variants:                            # optional: else one variant named "default"
      mean40:
        env_kwargs: {segment_params: "dict(mean=40, std=10, min_length=10)"}
        hyperparams: {decoder_noise: "'learned'"}   # rl-zoo3 -params syntax
        eval_env_kwargs: {}              # optional: evaluate under other env kwargs (mismatch)
        algos: [secbad_ppo]              # optional: only these algorithms
      mean40_same_hazard:
        model_from: mean40               # trains nothing: evaluates the models of variant mean40
        eval_load_kwargs: {trajectory_hazard: "'same'"}   # evaluate.py --load-kwargs (test-time settings)
      mean80:
        models_from: {grid: main.yml, variant: default}   # trains nothing: evaluates the runs of
                                         # another grid (its settings and budgets; path relative to this file)

A ``models_from`` run whose model is not on this machine (the other grid ran elsewhere) takes the
other grid's summary of that model where it was evaluated the same way (env kwargs, episodes, seeds,
load kwargs), so a grid resumed from committed summaries needs no models of the grids it builds on.

Before any run starts, ``python -m sb3_secbad.experiments run`` checks (:func:`check_runs`) that
every env id is registered and every algorithm has a zoo entry for it; a malformed file or a bad
key is a one-line error too.

Paths are relative to the working directory the grid runs in (the checkout, usually), except
``models_from.grid``; the runs execute the package's modules (``python -m sb3_secbad.cli.train``),
so an installed package runs a grid without a checkout. A run's summary is
``<results>/<env>/<variant>/<algo>/seed<seed>.json``; a run whose summary exists is finished.
"""

import dataclasses
import json
import pathlib
from typing import Any, Dict, List, NamedTuple, Optional, Tuple

import yaml

from sb3_secbad.episodes import EPISODE_SETS, episode_set

#: keys a grid file may have
GRID_KEYS = {
    "name",
    "algos",
    "envs",
    "seeds",
    "n_timesteps",
    "budgets",
    "eval_episodes",
    "eval_seed",
    "episodes",
    "eval_freq",
    "checkpoint_freq",
    "results",
    "logs",
    "variants",
}
#: keys a variant may have
VARIANT_KEYS = {"env_kwargs", "hyperparams", "eval_env_kwargs", "eval_load_kwargs", "algos", "model_from", "models_from"}
#: the variant of a grid that names none
DEFAULT_VARIANT = "default"


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run of a grid and its evaluation.

    :param grid: the grid's name
    :param algo: algorithm (a ``train.py --algo`` name)
    :param env_id: environment id
    :param seed: training seed
    :param variant: the variant's name
    :param env_kwargs: ``train.py --env-kwargs`` (rl-zoo3 syntax: values are Python expressions)
    :param hyperparams: ``train.py -params`` overrides (rl-zoo3 syntax)
    :param eval_env_kwargs: the env kwargs of the evaluation (default: ``env_kwargs``)
    :param n_timesteps: budget (``None``: the zoo entry's)
    :param eval_episodes: held-out evaluation episodes
    :param eval_seed: seed of the first evaluation episode
    :param eval_freq: steps between rl-zoo3's periodic evaluations (the learning curve)
    :param results: folder of the summaries
    :param logs: folder of the models and logs
    :param checkpoint_freq: steps between resumable checkpoints (``train.py --checkpoint-freq``): a
        run killed part-way continues from its last one when the grid is started again
    :param eval_load_kwargs: algorithm attributes replaced when the model is loaded for the
        evaluation (``evaluate.py --load-kwargs``, rl-zoo3 syntax): test-time settings
    :param model_from: another variant whose model of the same algorithm, env and seed this run
        evaluates (it trains nothing); ``None``: the run trains its own
    :param model_logs: the logs folder of the grid that trains the model of ``model_from``
        (``None``: this grid's)
    :param summary_from: the summary of another grid's run that evaluated the same model in the
        same way (same env kwargs, episodes, seeds and load kwargs): where that model is not on
        this machine (its grid ran elsewhere), the run takes its evaluation from there instead of
        failing (``None``: no such summary, the model must be here)
    """

    grid: str
    algo: str
    env_id: str
    seed: int
    variant: str
    env_kwargs: Dict[str, Any]
    hyperparams: Dict[str, Any]
    eval_env_kwargs: Dict[str, Any]
    n_timesteps: Optional[int]
    eval_episodes: int
    eval_seed: int
    eval_freq: int
    results: str
    logs: str
    checkpoint_freq: int = 50_000
    eval_load_kwargs: Dict[str, Any] = dataclasses.field(default_factory=dict)
    model_from: Optional[str] = None
    model_logs: Optional[str] = None
    summary_from: Optional[str] = None

    @property
    def key(self) -> str:
        """``<env>/<variant>/<algo>/seed<seed>``: the run's place in the results and logs folders."""
        return f"{self.env_id}/{self.variant}/{self.algo}/seed{self.seed}"

    @property
    def model_key(self) -> str:
        """The key of the run that trains this run's model: its own, or that of ``model_from``."""
        return self.key if self.model_from is None else f"{self.env_id}/{self.model_from}/{self.algo}/seed{self.seed}"

    def summary_path(self, root: pathlib.Path) -> pathlib.Path:
        return root / self.results / f"{self.key}.json"

    def log_folder(self, root: pathlib.Path) -> pathlib.Path:
        """The run's own ``train.py -f`` folder (one per run: parallel runs never share a run id)."""
        return root / self.logs / self.key

    def model_folder(self, root: pathlib.Path) -> pathlib.Path:
        """The ``train.py -f`` folder of the run that trains this run's model."""
        return root / (self.model_logs or self.logs) / self.model_key


def _expect(condition: bool, where: str, expected: str, given: Any) -> None:
    if not condition:
        raise ValueError(f"{where}: expected {expected}, got {given!r}")


def _kwargs(where: str, value: Any) -> Dict[str, Any]:
    value = {} if value is None else value
    _expect(isinstance(value, dict), where, "a mapping", value)
    return dict(value)


def load_grid(path: pathlib.Path) -> List[RunSpec]:
    """The runs of a grid file (see the module docstring): seed by seed, then env, variant and
    algorithm in declaration order.

    :param path: the YAML file
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"grid: expected a YAML file, got {str(path)!r} (no such file)")
    try:
        spec = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = "" if mark is None else f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(error, "problem", None) or type(error).__name__
        raise ValueError(f"{path}: expected a YAML file, got a parse error{where}: {problem}") from None
    _expect(isinstance(spec, dict), f"{path}", "a mapping of grid keys", spec)
    unknown = set(spec) - GRID_KEYS
    _expect(not unknown, f"{path}", f"keys among {sorted(GRID_KEYS)}", sorted(unknown))
    for key in ("algos", "envs", "seeds"):
        value = spec.get(key)
        _expect(isinstance(value, list) and len(value) > 0, f"{path}: {key}", "a non-empty list", value)
    _expect(all(isinstance(seed, int) for seed in spec["seeds"]), f"{path}: seeds", "integers", spec["seeds"])
    name = spec.get("name", path.stem)
    n_timesteps = spec.get("n_timesteps")
    if n_timesteps is not None:
        _expect(float(n_timesteps) >= 1, f"{path}: n_timesteps", "a budget >= 1 step", n_timesteps)
        n_timesteps = int(float(n_timesteps))
    budgets = _kwargs(f"{path}: budgets", spec.get("budgets"))
    for algo, budget in budgets.items():
        _expect(isinstance(budget, (int, float)) and budget >= 1, f"{path}: budgets.{algo}", "a budget >= 1 step", budget)
    variants = spec.get("variants") or {DEFAULT_VARIANT: {}}
    _expect(isinstance(variants, dict), f"{path}: variants", "a mapping of names to overrides", variants)
    prepared = []
    for variant, overrides in variants.items():
        overrides = _kwargs(f"{path}: variants.{variant}", overrides)
        unknown = set(overrides) - VARIANT_KEYS
        _expect(not unknown, f"{path}: variants.{variant}", f"keys among {sorted(VARIANT_KEYS)}", sorted(unknown))
        env_kwargs = _kwargs(f"{path}: variants.{variant}.env_kwargs", overrides.get("env_kwargs"))
        model_from = overrides.get("model_from")
        sources = None
        if overrides.get("models_from") is not None:
            sources = _other_grid_runs(path, variant, overrides)
            overrides = {key: value for key, value in overrides.items() if key != "models_from"}
        if model_from is not None:
            source = variants.get(model_from)
            _expect(
                model_from != variant and isinstance(source, dict) and source.get("model_from") is None,
                f"{path}: variants.{variant}.model_from",
                "another variant of the grid that trains its models",
                model_from,
            )
            trained = set(overrides.get("algos", spec["algos"])) - set(source.get("algos", spec["algos"]))
            _expect(not trained, f"{path}: variants.{variant}.algos", f"algorithms that {model_from} trains", sorted(trained))
            for key in ("env_kwargs", "hyperparams"):
                _expect(
                    not overrides.get(key),
                    f"{path}: variants.{variant}.{key}",
                    "none with model_from (it trains nothing)",
                    overrides.get(key),
                )
            # the model's settings, as the variant that trains it has them
            env_kwargs = _kwargs(f"{path}: variants.{model_from}.env_kwargs", source.get("env_kwargs"))
            overrides = {**overrides, "hyperparams": source.get("hyperparams")}
        eval_env_kwargs = overrides.get("eval_env_kwargs")
        prepared.append(
            (
                str(variant),
                overrides.get("algos", spec["algos"]),
                dict(
                    env_kwargs=env_kwargs,
                    hyperparams=_kwargs(f"{path}: variants.{variant}.hyperparams", overrides.get("hyperparams")),
                    eval_env_kwargs=env_kwargs
                    if eval_env_kwargs is None
                    else _kwargs(f"{path}: variants.{variant}.eval_env_kwargs", eval_env_kwargs),
                    eval_load_kwargs=_kwargs(
                        f"{path}: variants.{variant}.eval_load_kwargs", overrides.get("eval_load_kwargs")
                    ),
                    model_from=None if model_from is None else str(model_from),
                ),
                sources,
            )
        )
    validation = EPISODE_SETS["validation"]
    eval_seed = int(spec.get("eval_seed", validation.seed))
    eval_episodes = int(spec.get("eval_episodes", validation.n_episodes))
    if "episodes" in spec:
        _expect(
            "eval_seed" not in spec and "eval_episodes" not in spec,
            f"{path}: episodes",
            "no eval_seed or eval_episodes beside it (the set gives both)",
            {key: spec[key] for key in ("eval_seed", "eval_episodes") if key in spec},
        )
        try:
            eval_seed, eval_episodes = episode_set(spec["episodes"])
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
    shared = dict(
        grid=name,
        eval_episodes=eval_episodes,
        eval_seed=eval_seed,
        eval_freq=int(spec.get("eval_freq", 50_000)),
        checkpoint_freq=int(spec.get("checkpoint_freq", 50_000)),
        results=str(spec.get("results", f"docs/results/{name}/runs")),
        logs=str(spec.get("logs", f"logs/grid/{name}")),
    )
    # seeds outermost: a grid stopped part-way leaves whole comparisons (every env, variant and
    # algorithm) for its first seeds rather than every seed of its first cells
    runs = []
    for seed in spec["seeds"]:
        for env_id in spec["envs"]:
            for variant, algos, overrides, sources in prepared:
                for algo in algos:
                    budget = int(float(budgets[algo])) if algo in budgets else n_timesteps
                    run = RunSpec(
                        algo=algo, env_id=env_id, seed=seed, variant=variant, n_timesteps=budget, **overrides, **shared
                    )
                    if sources is not None:
                        run = _evaluating(run, sources, f"{path}: variants.{variant}.models_from")
                    runs.append(run)
    return runs


class _OtherGrid(NamedTuple):
    """What a ``models_from`` variant takes from another grid."""

    #: the runs of the named variant, by (algo, env, seed)
    runs: Dict[Tuple[str, str, int], RunSpec]
    #: whether the variant gives its own ``eval_env_kwargs`` (else the other runs' env kwargs)
    own_eval_env_kwargs: bool


def _other_grid_runs(path: pathlib.Path, variant: str, overrides: Dict[str, Any]) -> _OtherGrid:
    """The runs of the other grid and variant that ``models_from`` names."""
    where = f"{path}: variants.{variant}.models_from"
    source = overrides["models_from"]
    _expect(
        isinstance(source, dict) and set(source) == {"grid", "variant"},
        where,
        "a mapping with the keys grid (a grid file, relative to this one) and variant",
        source,
    )
    for key in ("model_from", "env_kwargs", "hyperparams"):
        _expect(
            not overrides.get(key),
            f"{path}: variants.{variant}.{key}",
            "none with models_from (it trains nothing)",
            overrides.get(key),
        )
    other = (path.parent / str(source["grid"])).resolve()
    _expect(
        other != path.resolve(), f"{where}.grid", "another grid file (model_from names a variant of this one)", source["grid"]
    )
    runs = {
        (run.algo, run.env_id, run.seed): run
        for run in load_grid(other)
        if run.variant == str(source["variant"]) and run.model_from is None
    }
    _expect(bool(runs), f"{where}.variant", f"a variant of {source['grid']} that trains its models", source["variant"])
    return _OtherGrid(runs, overrides.get("eval_env_kwargs") is not None)


def _evaluating(run: RunSpec, other: _OtherGrid, where: str) -> RunSpec:
    """``run`` as the evaluation of the matching run of another grid: its model, settings and budget."""
    source = other.runs.get((run.algo, run.env_id, run.seed))
    _expect(
        source is not None,
        where,
        "a grid with a run of every algorithm, env and seed of this variant",
        f"no {run.algo} on {run.env_id} with seed {run.seed} there",
    )
    run = dataclasses.replace(
        run,
        env_kwargs=source.env_kwargs,
        hyperparams=source.hyperparams,
        eval_env_kwargs=run.eval_env_kwargs if other.own_eval_env_kwargs else source.env_kwargs,
        n_timesteps=source.n_timesteps,
        model_from=source.variant,
        model_logs=source.logs,
    )
    same_evaluation = all(
        getattr(run, name) == getattr(source, name)
        for name in ("eval_env_kwargs", "eval_load_kwargs", "eval_episodes", "eval_seed")
    )
    if not same_evaluation:
        return run
    return dataclasses.replace(run, summary_from=str(pathlib.Path(source.results) / f"{source.key}.json"))


def check_runs(runs: List[RunSpec]) -> None:
    """Check, before any run starts, that every run names a registered env id and an algorithm with a
    zoo entry for that env (what ``train.py`` would otherwise stop at, one run at a time).

    :param runs: the runs of the grids
    """
    import gymnasium

    import envs  # noqa: F401  (registers the environment ids)
    from sb3_secbad.zoo import ZOO_CONFIGS, zoo_algorithms, zoo_entries

    env_ids = sorted({run.env_id for run in runs})
    unknown_envs = [env_id for env_id in env_ids if env_id not in gymnasium.registry]
    _expect(not unknown_envs, "grid: envs", "registered gymnasium env ids (envs registers ours)", unknown_envs)
    known_algos = zoo_algorithms()
    unknown_algos = sorted({run.algo for run in runs} - set(known_algos))
    _expect(not unknown_algos, "grid: algos", f"algorithms with a zoo entry in {ZOO_CONFIGS}: {known_algos}", unknown_algos)
    missing = []
    for algo in sorted({run.algo for run in runs}):
        entries = zoo_entries(algo)
        missing += [
            f"{algo} on {env_id}"
            for env_id in sorted({run.env_id for run in runs if run.algo == algo})
            if env_id not in entries
        ]
    _expect(not missing, "grid", "a zoo entry for every algorithm and env", missing)


def read_summaries(folder: pathlib.Path) -> List[Dict[str, Any]]:
    """Every run summary under ``folder`` (the JSON files the runner wrote), sorted by run key."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ValueError(f"results: expected a folder of run summaries, got {str(folder)!r} (no such folder)")
    summaries = [json.loads(path.read_text()) for path in sorted(folder.rglob("seed*.json"))]
    return sorted(summaries, key=lambda summary: summary["key"])
