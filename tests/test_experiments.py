"""Experiment grids: the YAML, a tiny grid on a local Ray instance, resumption, failures, rliable aggregates."""

import dataclasses
import json
import os
import pathlib
import re
from typing import Optional

import numpy as np
import pytest
import yaml

from sb3_secbad.experiments import load_grid, read_summaries
from sb3_secbad.experiments.__main__ import main, remaining_time
from sb3_secbad.experiments.aggregate import aggregate, comparison, trend
from sb3_secbad.experiments.runner import evaluate_arguments, find_checkout, run_grid, run_one, train_arguments
from sb3_secbad.experiments.significance import holm, mann_whitney_p, stratified_p
from sb3_secbad.provenance import checkout_commit

ROOT = pathlib.Path(__file__).resolve().parents[1]


def write_grid(path: pathlib.Path, **spec) -> pathlib.Path:
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def test_grid_expands_variants_and_limits_their_algorithms(tmp_path):
    grid = write_grid(
        tmp_path / "g.yml",
        algos=["secbad_ppo", "ppo"],
        envs=["SeCBAD-CheetahDir-v0"],
        seeds=[0, 1],
        n_timesteps=1e5,
        budgets={"ppo": 5e4},
        variants={
            "default": {},
            "mean40": {
                "env_kwargs": {"segment_params": "dict(mean=40, std=10, min_length=10)"},
                "hyperparams": {"decoder_noise": "'learned'", "vae_updates": 4},
                "eval_env_kwargs": {},
                "algos": ["secbad_ppo"],
            },
        },
    )
    runs = load_grid(grid)
    assert [run.key for run in runs] == [
        "SeCBAD-CheetahDir-v0/default/secbad_ppo/seed0",
        "SeCBAD-CheetahDir-v0/default/ppo/seed0",
        "SeCBAD-CheetahDir-v0/mean40/secbad_ppo/seed0",
        "SeCBAD-CheetahDir-v0/default/secbad_ppo/seed1",
        "SeCBAD-CheetahDir-v0/default/ppo/seed1",
        "SeCBAD-CheetahDir-v0/mean40/secbad_ppo/seed1",
    ]
    assert [run.n_timesteps for run in runs[:3]] == [100_000, 50_000, 100_000]  # ppo's own budget
    run = runs[-1]
    assert run.n_timesteps == 100_000 and run.grid == "g" and run.results == "docs/results/g/runs"
    arguments = train_arguments(run, pathlib.Path("logs/x"))
    assert arguments[:8] == ["--algo", "secbad_ppo", "--env", "SeCBAD-CheetahDir-v0", "--seed", "1", "-f", "logs/x"]
    assert arguments[arguments.index("-n") + 1] == "100000" and arguments[arguments.index("--num-threads") + 1] == "1"
    assert arguments[arguments.index("--env-kwargs") + 1] == "segment_params:dict(mean=40, std=10, min_length=10)"
    assert arguments[arguments.index("-params") + 1 :] == ["decoder_noise:'learned'", "vae_updates:4"]
    # an empty eval_env_kwargs evaluates on the default env: the mismatch experiment's form
    assert "--env-kwargs" not in evaluate_arguments(run, pathlib.Path("logs/x"), pathlib.Path("e.json"))
    mismatch = dataclasses.replace(run, eval_env_kwargs={"segment_params": "dict(mean=80)"})
    arguments = evaluate_arguments(mismatch, pathlib.Path("logs/x"), pathlib.Path("e.json"))
    assert arguments[arguments.index("--env-kwargs") + 1 :] == ["segment_params:dict(mean=80)"]


def test_evaluation_only_variants_take_the_model_and_settings_of_another(tmp_path):
    grid = write_grid(
        tmp_path / "g.yml",
        algos=["secbad_ppo"],
        envs=["E"],
        seeds=[0],
        variants={
            "learned": {"env_kwargs": {"noise_std": 0.1}, "hyperparams": {"decoder_noise": "'learned'"}},
            "learned_same": {"model_from": "learned", "eval_load_kwargs": {"trajectory_hazard": "'same'"}},
        },
    )
    trains, evaluates = load_grid(grid)
    assert trains.model_from is None and trains.model_key == trains.key == "E/learned/secbad_ppo/seed0"
    assert evaluates.model_from == "learned" and evaluates.model_key == "E/learned/secbad_ppo/seed0"
    assert (
        evaluates.key == "E/learned_same/secbad_ppo/seed0"
        and evaluates.model_folder(tmp_path) == tmp_path / "logs/grid/g" / trains.key
    )
    assert evaluates.hyperparams == trains.hyperparams and evaluates.env_kwargs == evaluates.eval_env_kwargs == {
        "noise_std": 0.1
    }
    arguments = evaluate_arguments(evaluates, pathlib.Path("logs/x"), pathlib.Path("e.json"))
    assert arguments[arguments.index("--load-kwargs") + 1 :] == ["trajectory_hazard:'same'"]
    assert "--load-kwargs" not in evaluate_arguments(trains, pathlib.Path("logs/x"), pathlib.Path("e.json"))


def test_variants_can_evaluate_the_runs_of_another_grid(tmp_path):
    source = write_grid(
        tmp_path / "main.yml",
        name="main",
        algos=["ppo", "secbad_ppo"],
        envs=["E"],
        seeds=[0, 1],
        budgets={"ppo": 1000},
        variants={"default": {"env_kwargs": {"noise_std": 0.1}, "hyperparams": {"n_epochs": 2}}},
    )
    (tmp_path / "sub").mkdir()
    grid = write_grid(
        tmp_path / "sub" / "segments.yml",
        name="segments",
        algos=["secbad_ppo"],
        envs=["E"],
        seeds=[1],
        variants={
            "mean80": {"models_from": {"grid": "../main.yml", "variant": "default"}},
            "mismatch": {"models_from": {"grid": "../main.yml", "variant": "default"}, "eval_env_kwargs": {}},
            "mean40": {"env_kwargs": {"noise_std": 0.5}},
        },
    )
    reused, mismatch, trained = load_grid(grid)
    main_run = next(run for run in load_grid(source) if run.algo == "secbad_ppo" and run.seed == 1)
    assert reused.key == "E/mean80/secbad_ppo/seed1" and reused.model_key == main_run.key
    assert reused.model_folder(tmp_path) == tmp_path / "logs/grid/main" / main_run.key
    assert (reused.env_kwargs, reused.hyperparams, reused.n_timesteps) == (
        main_run.env_kwargs,
        main_run.hyperparams,
        main_run.n_timesteps,
    )
    assert reused.eval_env_kwargs == {"noise_std": 0.1} and mismatch.eval_env_kwargs == {}
    assert reused.log_folder(tmp_path) == tmp_path / "logs/grid/segments" / reused.key
    assert trained.model_logs is None and trained.model_folder(tmp_path) == trained.log_folder(tmp_path)
    of_ppo = write_grid(
        tmp_path / "sub" / "ppo.yml",
        algos=["ppo"],
        envs=["E"],
        seeds=[0],
        n_timesteps=5000,
        variants={"v": {"models_from": {"grid": "../main.yml", "variant": "default"}}},
    )
    assert [run.n_timesteps for run in load_grid(of_ppo)] == [1000]  # the other grid's budget, not this one's

    for variants, message in (
        ({"v": {"models_from": {"grid": "../main.yml"}}}, "variants.v.models_from: expected a mapping with the keys grid"),
        (
            {"v": {"models_from": {"grid": "../main.yml", "variant": "default"}, "hyperparams": {"n_epochs": 3}}},
            "variants.v.hyperparams: expected none with models_from (it trains nothing)",
        ),
        (
            {"v": {"models_from": {"grid": "../main.yml", "variant": "nope"}}},
            "variants.v.models_from.variant: expected a variant of ../main.yml that trains its models, got 'nope'",
        ),
        (
            {"v": {"models_from": {"grid": "segments.yml", "variant": "v"}}},
            "variants.v.models_from.grid: expected another grid file",
        ),
    ):
        with pytest.raises(ValueError, match=re.escape(message)):
            load_grid(write_grid(grid, name="segments", algos=["secbad_ppo"], envs=["E"], seeds=[1], variants=variants))
    with pytest.raises(ValueError, match=re.escape("no ppo on E with seed 7 there")):
        load_grid(
            write_grid(
                grid,
                algos=["ppo"],
                envs=["E"],
                seeds=[7],
                variants={"v": {"models_from": {"grid": "../main.yml", "variant": "default"}}},
            )
        )


def test_a_model_on_another_machine_is_evaluated_by_its_grids_summary(tmp_path):
    """A models_from run whose model is not here (its grid ran elsewhere) takes the other grid's
    summary where that one evaluated the same model in the same way, and fails otherwise."""
    shared = dict(envs=["E"], seeds=[0], eval_episodes=4, logs=str(tmp_path / "logs_main"))
    write_grid(tmp_path / "main.yml", name="main", algos=["ppo"], results=str(tmp_path / "main_runs"), **shared)
    reuse = {"models_from": {"grid": "main.yml", "variant": "default"}}

    def noise_grid(eval_episodes):
        return write_grid(
            tmp_path / "noise.yml",
            name="noise",
            algos=["ppo"],
            envs=["E"],
            seeds=[0],
            eval_episodes=eval_episodes,
            results=str(tmp_path / "noise_runs"),
            logs=str(tmp_path / "logs_noise"),
            variants={"same": reuse, "mismatch": {**reuse, "eval_env_kwargs": {"noise_std": 0.4}}},
        )

    assert [run.summary_from for run in load_grid(noise_grid(20))] == [None, None]  # other episodes: not the same
    same, mismatch = load_grid(noise_grid(4))
    assert same.summary_from == str(tmp_path / "main_runs" / "E/default/ppo/seed0.json") and mismatch.summary_from is None
    with pytest.raises(RuntimeError, match="no trained model of E/default/ppo/seed0"):
        run_one(dataclasses.asdict(same), str(ROOT), allow_dirty=True)  # the other grid's summary is not there either
    source = {
        "key": "E/default/ppo/seed0",
        "variant": "default",
        "grid": "main",
        "commit": "abc",
        "host": "elsewhere",
        "settings": {"n_timesteps": "1000"},
        "evaluation": {"returns": [1.0, 2.0, 3.0, 4.0], "return_mean": 2.5},
        "learning_curve": {"timesteps": [500, 1000], "returns": [0.5, 2.0]},
        "wall_time_s": {"train": 60.0, "train_total": 60.0, "evaluate": 2.0},
    }
    pathlib.Path(same.summary_from).parent.mkdir(parents=True)
    pathlib.Path(same.summary_from).write_text(json.dumps(source))
    summary = run_one(dataclasses.asdict(same), str(ROOT), allow_dirty=True)
    assert summary["key"] == same.key == "E/same/ppo/seed0" and (summary["variant"], summary["grid"]) == ("same", "noise")
    for name in ("commit", "host", "settings", "evaluation", "learning_curve"):
        assert summary[name] == source[name]
    assert summary["summary_from"] == same.summary_from and summary["wall_time_s"]["train"] is None
    with pytest.raises(RuntimeError, match="no trained model"):  # evaluated otherwise: must run here
        run_one(dataclasses.asdict(mismatch), str(ROOT), allow_dirty=True)


@pytest.mark.parametrize(
    "spec, message",
    [
        (dict(algos=[], envs=["E"], seeds=[0]), "algos: expected a non-empty list, got []"),
        (dict(algos=["ppo"], envs=["E"], seeds=[0], budget=3), "expected keys among"),
        (dict(algos=["ppo"], envs=["E"], seeds=["a"]), "seeds: expected integers"),
        (dict(algos=["ppo"], envs=["E"], seeds=[0], budgets={"ppo": 0}), "budgets.ppo: expected a budget >= 1 step"),
        (dict(algos=["ppo"], envs=["E"], seeds=[0], variants={"v": {"kwargs": {}}}), "variants.v: expected keys among"),
        (dict(algos=["ppo"], envs=["E"], seeds=[0], variants={"v": {"env_kwargs": [1]}}), "env_kwargs: expected a mapping"),
        (
            dict(algos=["ppo"], envs=["E"], seeds=[0], variants={"v": {"model_from": "w"}}),
            "variants.v.model_from: expected another variant of the grid that trains its models, got 'w'",
        ),
        (
            dict(
                algos=["ppo"],
                envs=["E"],
                seeds=[0],
                variants={"a": {}, "v": {"model_from": "a", "hyperparams": {"n_epochs": 2}}},
            ),
            "variants.v.hyperparams: expected none with model_from (it trains nothing)",
        ),
        (
            dict(algos=["ppo", "sac"], envs=["E"], seeds=[0], variants={"a": {"algos": ["ppo"]}, "v": {"model_from": "a"}}),
            "variants.v.algos: expected algorithms that a trains, got ['sac']",
        ),
        (
            dict(algos=["ppo"], envs=["E"], seeds=[0], episodes="holdout"),
            "episodes: expected one of ['codebook', 'monitor', 'test', 'validation']",
        ),
        (
            dict(algos=["ppo"], envs=["E"], seeds=[0], episodes="test", eval_seed=3),
            "episodes: expected no eval_seed or eval_episodes beside it (the set gives both), got {'eval_seed': 3}",
        ),
    ],
)
def test_bad_grid_files_are_rejected_with_the_key(tmp_path, spec, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        load_grid(write_grid(tmp_path / "bad.yml", **spec))


def test_cli_lists_runs_and_rejects_a_missing_grid(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    grid = write_grid(tmp_path / "g.yml", algos=["ppo"], envs=["SeCBAD-GridWorld-v0"], seeds=[3], results=str(tmp_path / "r"))
    assert main(["run", str(grid), "--dry-run"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert listed[0].split() == ["to", "run", "SeCBAD-GridWorld-v0/default/ppo/seed3"]
    assert listed[1].startswith("0 finished, 1 to run (1 train); 0 of those have a finished run")
    grid = write_grid(
        tmp_path / "h.yml", algos=["ppo", "secbad_ppo"], envs=["SeCBAD-GridWorld-v0"], seeds=[3], results=str(tmp_path / "r")
    )
    assert main(["run", str(grid), "--dry-run", "--algos", "secbad_ppo"]) == 0
    assert [line.split() for line in capsys.readouterr().out.splitlines()[:-1]] == [
        ["to", "run", "SeCBAD-GridWorld-v0/default/secbad_ppo/seed3"]
    ]
    assert main(["run", str(grid), "--dry-run", "--algos", "sac"]) == 2
    assert "--algos: expected some of ['ppo', 'secbad_ppo'], got ['sac']" in capsys.readouterr().err
    grid = write_grid(
        tmp_path / "v.yml",
        algos=["ppo"],
        envs=["SeCBAD-GridWorld-v0"],
        seeds=[3],
        results=str(tmp_path / "r"),
        variants={"a": {}, "b": {"hyperparams": {"n_epochs": 2}}},
    )
    assert main(["run", str(grid), "--dry-run", "--variants", "b"]) == 0
    assert [line.split() for line in capsys.readouterr().out.splitlines()[:-1]] == [
        ["to", "run", "SeCBAD-GridWorld-v0/b/ppo/seed3"]
    ]
    assert main(["run", str(grid), "--dry-run", "--variants", "c"]) == 2
    assert "--variants: expected some of ['a', 'b'], got ['c']" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "none.yml")]) == 2
    assert "grid: expected a YAML file" in capsys.readouterr().err
    # the runs' relative paths start from the working directory; the code is the package's, wherever that is
    assert find_checkout(ROOT / "tests") == ROOT / "tests"
    with pytest.raises(ValueError, match="checkout: expected a folder for the grid's relative paths"):
        find_checkout(tmp_path / "none")


@pytest.mark.parametrize(
    "spec, message",
    [
        (
            dict(algos=["secbad_ppo", "nonsense_algo"], envs=["SeCBAD-GridWorld-v0"], seeds=[0]),
            "grid: algos: expected algorithms with a zoo entry in",
        ),
        (dict(algos=["ppo"], envs=["SeCBAD-Nope-v0"], seeds=[0]), "grid: envs: expected registered gymnasium env ids"),
        (
            dict(algos=["ppo"], envs=["CartPole-v1"], seeds=[0]),
            "grid: expected a zoo entry for every algorithm and env, got ['ppo on CartPole-v1']",
        ),
    ],
)
def test_a_grid_naming_what_cannot_run_is_one_line_before_any_run(tmp_path, capsys, monkeypatch, spec, message):
    """Before the check, --dry-run listed such a grid as "to run, about 0.0 h of one core"."""
    monkeypatch.chdir(ROOT)
    assert main(["run", str(write_grid(tmp_path / "g.yml", **spec, results=str(tmp_path / "r"))), "--dry-run"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and message in captured.err and len(captured.err.splitlines()) == 1
    if "nonsense" in str(spec):
        assert "got ['nonsense_algo']" in captured.err


def test_malformed_yaml_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    grid = tmp_path / "broken.yml"
    grid.write_text("name: x\nalgos: [ppo\nenvs: [SeCBAD-GridWorld-v0]\n")
    assert main(["run", str(grid), "--dry-run"]) == 2
    error = capsys.readouterr().err
    assert f"{grid}: expected a YAML file, got a parse error at line 3, column 5" in error
    assert len(error.splitlines()) == 1


def test_tiny_grid_on_ray_resumes_and_survives_a_failing_run(tmp_path):
    """2 algorithms x 1 env x 2 seeds x 2,048 steps on a local Ray instance, plus a variant whose
    runs fail (a negative n_steps): the others finish, the failures come back with their
    traceback, and a second start skips what is finished."""
    grid = write_grid(
        tmp_path / "tiny.yml",
        name="tiny",
        algos=["ppo", "secbad_ppo"],
        envs=["SeCBAD-GridWorld-v0"],
        seeds=[0, 1],
        n_timesteps=2048,
        eval_episodes=2,
        eval_freq=1024,
        results=str(tmp_path / "results"),
        logs=str(tmp_path / "logs"),
        variants={
            "default": {},
            "broken": {"hyperparams": {"n_steps": -1}, "algos": ["ppo"]},
            "same_hazard": {
                "model_from": "default",
                "algos": ["secbad_ppo"],
                "eval_load_kwargs": {"trajectory_hazard": "'same'"},
            },
            "of_broken": {"model_from": "broken", "algos": ["ppo"]},
        },
    )
    runs = load_grid(grid)
    report = run_grid(runs, ROOT, num_cpus=2, progress=False, allow_dirty=True)
    good = [run.key for run in runs if run.variant in ("default", "same_hazard")]
    assert sorted(report["finished"]) == sorted(good) and report["skipped"] == []
    assert sorted(report["failed"]) == [
        "SeCBAD-GridWorld-v0/broken/ppo/seed0",
        "SeCBAD-GridWorld-v0/broken/ppo/seed1",
        "SeCBAD-GridWorld-v0/of_broken/ppo/seed0",
        "SeCBAD-GridWorld-v0/of_broken/ppo/seed1",
    ]
    assert all(
        "sb3_secbad.cli.train exited with status" in text for text in report["failed"].values()
    )  # of_broken: its trainer's

    summaries = read_summaries(tmp_path / "results")
    assert [summary["key"] for summary in summaries] == sorted(good)
    for summary in summaries:
        assert len(summary["evaluation"]["returns"]) == 2 and summary["settings"]["n_timesteps"] == "2048"
        assert summary["learning_curve"]["timesteps"] == [1024, 2048]
        if summary["model_from"] is not None:
            continue
        assert summary["wall_time_s"]["train"] > 0
        # the commit the model was trained at (train.py wrote it into the run folder) and evaluated at
        assert summary["train_commits"] == [summary["evaluate_commit"]] == [checkout_commit(ROOT)]
        assert summary["allow_dirty"] is True
        # the model stays in the logs folder, in rl-zoo3's layout; the summary names where
        assert (
            tmp_path / "logs" / summary["key"] / summary["algo"] / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
        ).is_file()
    secbad = next(summary for summary in summaries if summary["algo"] == "secbad_ppo")
    assert "f1_effective" in secbad["evaluation"]
    # the evaluation-only variant evaluated the default variant's model, trained once
    for seed in (0, 1):
        default, same = (
            next(s for s in summaries if s["key"] == f"SeCBAD-GridWorld-v0/{variant}/secbad_ppo/seed{seed}")
            for variant in ("default", "same_hazard")
        )
        assert same["model_from"] == "default" and same["wall_time_s"]["train"] is None
        assert same["settings"] == default["settings"] and same["learning_curve"] == default["learning_curve"]
        assert not (tmp_path / "logs" / same["key"] / "secbad_ppo").exists()  # nothing trained in its folder
        assert (tmp_path / "logs" / same["key"] / "evaluation.json").is_file()

    # a run whose model exists is evaluated, not retrained
    reused = next(run for run in runs if run.variant == "default")
    reused.summary_path(ROOT).unlink()
    (tmp_path / "logs" / reused.key / "evaluation.json").unlink()
    assert run_grid([reused], ROOT, num_cpus=1, progress=False, allow_dirty=True)["finished"] == [reused.key]
    summary = json.loads(reused.summary_path(ROOT).read_text())
    assert summary["wall_time_s"]["train"] is None and len(summary["evaluation"]["returns"]) == 2

    written = {path: path.stat().st_mtime_ns for path in (tmp_path / "results").rglob("*.json")}
    finished_only = [run for run in runs if run.variant in ("default", "same_hazard")]
    again = run_grid(finished_only, ROOT, num_cpus=2, progress=False, allow_dirty=True)
    assert again == {"finished": [], "skipped": good, "failed": {}}
    assert {path: path.stat().st_mtime_ns for path in written} == written

    # another grid evaluates this one's models where they are, trains nothing
    other = write_grid(
        tmp_path / "other.yml",
        name="other",
        algos=["ppo"],
        envs=["SeCBAD-GridWorld-v0"],
        seeds=[0],
        eval_episodes=3,
        results=str(tmp_path / "other_results"),
        logs=str(tmp_path / "other_logs"),
        variants={"reused": {"models_from": {"grid": "tiny.yml", "variant": "default"}}},
    )
    (reused_elsewhere,) = load_grid(other)
    report = run_grid([reused_elsewhere], ROOT, num_cpus=1, progress=False, allow_dirty=True)
    assert report["finished"] == [reused_elsewhere.key]
    summary = json.loads(reused_elsewhere.summary_path(ROOT).read_text())
    source = json.loads((tmp_path / "results" / "SeCBAD-GridWorld-v0/default/ppo/seed0.json").read_text())
    assert summary["wall_time_s"]["train"] is None and len(summary["evaluation"]["returns"]) == 3
    assert summary["model_logs"] == str(tmp_path / "logs") and summary["settings"] == source["settings"]
    assert not (tmp_path / "other_logs" / reused_elsewhere.key / "ppo").exists()


def has_row(markdown: str, *cells: Optional[str]) -> bool:
    """Whether a table of the Markdown has a row whose first cells are ``cells`` (``None``: any;
    the last one a prefix), whatever the padding of its columns."""
    for line in markdown.splitlines():
        if line.startswith("|"):
            row = [cell.strip() for cell in line.strip().strip("|").split("|")]
            if len(row) >= len(cells) and all(
                cell is None or found == cell or (index == len(cells) - 1 and found.startswith(cell))
                for index, (cell, found) in enumerate(zip(cells, row))
            ):
                return True
    return False


def synthetic_summaries(scores):
    """Summaries holding only what the aggregate reads: ``scores[env][algo]`` = returns per seed."""
    return [
        {
            "key": f"{env}/default/{algo}/seed{seed}",
            "env_id": env,
            "algo": algo,
            "seed": seed,
            "variant": "default",
            "n_timesteps": 1_000_000,
            "evaluation": {"return_mean": value},
            "learning_curve": {"timesteps": [10, 20], "returns": [value / 2, value]},
        }
        for env, algos in scores.items()
        for algo, values in algos.items()
        for seed, value in enumerate(values)
    ]


def test_aggregate_matches_a_direct_numpy_computation(tmp_path):
    rng = np.random.default_rng(0)
    scores = {
        env: {
            "ppo": rng.normal(0, 10, 5),
            "oracle_ppo": rng.normal(100 * scale, 10, 5),
            "secbad_ppo": rng.normal(70 * scale, 20, 5),
            "varibad_ppo": rng.normal(50 * scale, 20, 5),
        }
        for env, scale in (("A", 1.0), ("B", 3.0))
    }
    result = aggregate(synthetic_summaries(scores), tmp_path, reps=200)

    normalised = {}
    for env, algos in scores.items():
        low, high = algos["ppo"].mean(), algos["oracle_ppo"].mean()
        normalised[env] = {algo: (values - low) / (high - low) for algo, values in algos.items()}
    for algo in ("secbad_ppo", "varibad_ppo", "ppo"):
        values = np.sort(np.concatenate([normalised[env][algo] for env in scores]))
        iqm = values[2:-2].mean()  # 10 scores: the middle half after cutting int(0.25 * 10) = 2 at each end
        iqm_point, low, high = result["overall"][algo]["iqm"]
        assert iqm_point == pytest.approx(iqm) and low <= iqm_point <= high
        assert result["overall"][algo]["mean"][0] == pytest.approx(values.mean())
    assert result["overall"]["ppo"]["mean"][0] == pytest.approx(0.0, abs=1e-12)
    assert result["overall"]["oracle_ppo"]["mean"][0] == pytest.approx(1.0)
    # P(secbad > varibad): per env, the share of seed pairs where secbad is higher, averaged over envs
    direct = np.mean(
        [(normalised[env]["secbad_ppo"][:, None] > normalised[env]["varibad_ppo"][None, :]).mean() for env in scores]
    )
    assert result["probability_of_improvement"]["varibad_ppo"]["estimate"][0] == pytest.approx(direct)
    # per env, on raw returns: the share of seed pairs, the difference of means, the exact p-values
    per_env = result["per_env_probability_of_improvement"]
    for env in scores:
        focus = scores[env]["secbad_ppo"]
        for other, entry in per_env[env].items():
            share = (focus[:, None] > scores[env][other][None, :]).mean()
            assert entry["estimate"][0] == pytest.approx(share)
            assert entry["difference_of_means"][0] == pytest.approx(focus.mean() - scores[env][other].mean())
            assert entry["p_greater"] == pytest.approx(mann_whitney_p(focus, scores[env][other], "greater"))
            assert entry["p_less"] == pytest.approx(mann_whitney_p(focus, scores[env][other], "less"))
            assert entry["n_seeds"] == [5, 5]
    assert per_env["B"]["ppo"]["estimate"] == [1.0, 1.0, 1.0] and per_env["B"]["ppo"]["p_greater"] == pytest.approx(1 / 252)
    # over envs: the stratified test on the normalised scores
    over_envs = result["probability_of_improvement"]["varibad_ppo"]
    strata = [(normalised[env]["secbad_ppo"], normalised[env]["varibad_ppo"]) for env in scores]
    assert over_envs["p_greater"] == pytest.approx(stratified_p(strata, "greater"))
    # Holm over the page's nine claims (3 others on each of 2 envs, 3 over envs), each direction apart
    claims = [per_env[env][other] for env in sorted(scores) for other in sorted(per_env[env])]
    claims += [result["probability_of_improvement"][other] for other in sorted(result["probability_of_improvement"])]
    assert result["n_claims"] == len(claims) == 9
    for direction in ("greater", "less"):
        adjusted = holm([entry[f"p_{direction}"] for entry in claims])
        assert [entry[f"holm_p_{direction}"] for entry in claims] == pytest.approx(adjusted.tolist())
    for entry in claims:
        expected = "holds" if entry["holm_p_greater"] < 0.05 else "reversed" if entry["holm_p_less"] < 0.05 else "not resolved"
        assert entry["verdict"] == expected
    assert per_env["B"]["ppo"]["verdict"] == "holds"  # 1/252 x at most 9 = 0.036
    # per env: the mean over seeds of the raw returns
    assert result["per_env"]["B"]["secbad_ppo"]["mean"][0] == pytest.approx(scores["B"]["secbad_ppo"].mean())
    assert {p.name for p in tmp_path.iterdir()} == {
        "aggregate.md",
        "aggregate.json",
        "aggregate_profiles.png",
        "aggregate_curves.png",
    }
    table = (tmp_path / "aggregate.md").read_text()
    assert has_row(table, "`secbad_ppo`", "5", "1e+06") and "P(improvement)" in table
    assert has_row(table, "`ppo`", "1.00 [1.00, 1.00]") and "This page makes 9 claims" in table
    assert not has_row(table, "`ppo`", "0.00 [0.00, 0.00]")
    assert "decided only from 5 seeds a side" in table
    assert json.loads((tmp_path / "aggregate.json").read_text())["normalised_envs"] == ["A", "B"]


def test_aggregate_intervals_depend_on_the_seed_and_the_scores_only(tmp_path):
    rng = np.random.default_rng(2)
    scores = {env: {algo: rng.normal(0, 10, 6) for algo in ("ppo", "oracle_ppo", "secbad_ppo")} for env in "AB"}
    with_fourth = {env: {**algos, "varibad_ppo": rng.normal(0, 10, 6)} for env, algos in scores.items()}
    results = []
    for global_seed, table in ((1, scores), (2, scores), (3, with_fourth)):
        np.random.seed(global_seed)  # rliable draws its resamples from numpy's global RNG
        before = np.random.get_state()
        results.append(aggregate(synthetic_summaries(table), tmp_path / str(global_seed), reps=300, plots=False))
        after = np.random.get_state()  # the caller's global RNG is left where it was
        assert np.array_equal(after[1], before[1]) and after[2:] == before[2:]
    first, second, third = results
    assert first == second  # another global RNG state: byte for byte the same intervals
    assert (tmp_path / "1" / "aggregate.md").read_text() == (tmp_path / "2" / "aggregate.md").read_text()
    for algo in ("ppo", "oracle_ppo", "secbad_ppo"):  # a fourth algorithm leaves the others' intervals alone
        assert third["overall"][algo] == first["overall"][algo]
        assert third["per_env"]["A"][algo] == first["per_env"]["A"][algo]
    lows = {first["overall"][algo]["iqm"][1] for algo in ("ppo", "oracle_ppo", "secbad_ppo")}
    assert len(lows) == 3  # real intervals: the three algorithms' bounds differ


def test_a_claim_over_envs_tests_the_seeds_of_its_own_pair(tmp_path):
    low, high = [0.0, 1.0, 2.0], [100.0, 101.0, 102.0]
    algos = {"ppo": low, "oracle_ppo": high, "secbad_ppo": [90.0, 91.0, 92.0], "varibad_ppo": low, "recurrent_ppo": low[:2]}
    result = aggregate(synthetic_summaries({"A": algos, "B": algos}), tmp_path, reps=100, plots=False)
    over_envs = result["probability_of_improvement"]
    # 3 against 3 on each env: 1/20 per env, 1/400 over two; 3 against 2: 1/10, 1/100
    assert over_envs["varibad_ppo"]["p_greater"] == pytest.approx(1 / 400)
    assert over_envs["recurrent_ppo"]["p_greater"] == pytest.approx(1 / 100)
    assert over_envs["recurrent_ppo"]["n_seeds"] == [3, 2]
    table = (tmp_path / "aggregate.md").read_text().split("on a random env")[1]
    # 12 claims: 1/400 x 12 = 0.03 holds (twice: ppo and varibad_ppo); 1/100 x 10 does not
    assert result["n_claims"] == 12
    assert has_row(table, "`varibad_ppo`", "1.00 [1.00, 1.00]")
    assert has_row(table, "`ppo`", "1.00 [1.00, 1.00]", None, "0.003 (0.03) / 1.000 (1.00)", "holds")
    assert has_row(table, "`recurrent_ppo`", "1.00 [1.00, 1.00]", None, "0.010 (0.10) / 1.000 (1.00)", "not resolved")


def test_an_env_left_out_of_the_over_env_aggregate_keeps_its_own_table(tmp_path):
    rng = np.random.default_rng(3)
    scores = {env: {algo: rng.normal(0, 10, 3) for algo in ("ppo", "oracle_ppo", "secbad_ppo")} for env in "ABC"}
    for env in scores:
        scores[env]["oracle_ppo"] += 30.0
    summaries = synthetic_summaries(scores)
    left = aggregate(summaries, tmp_path / "left", reps=200, plots=False, leave_out=["C"])
    two = aggregate([s for s in summaries if s["env_id"] != "C"], tmp_path / "two", reps=200, plots=False)
    # the over-env numbers are those of A and B alone; C's own table and claims stay (and count for Holm)
    assert left["normalised_envs"] == ["A", "B"] and left["left_out_of_overall"] == ["C"]
    assert left["overall"] == two["overall"]
    for other, entry in left["probability_of_improvement"].items():
        assert entry["estimate"] == two["probability_of_improvement"][other]["estimate"]
        assert entry["p_greater"] == two["probability_of_improvement"][other]["p_greater"]
    assert "C" in left["per_env"] and left["n_claims"] == two["n_claims"] + 2
    assert (
        "Left out of this aggregate and its claims (their tables above stay): `C`."
        in (tmp_path / "left" / "aggregate.md").read_text()
    )
    with pytest.raises(
        ValueError, match=r"leave_out: expected env ids of the variant's runs \(\['A', 'B', 'C'\]\), got \['D'\]"
    ):
        aggregate(summaries, tmp_path, plots=False, leave_out=["D"])


def test_aggregate_without_reference_algorithms_reports_raw_returns_only(tmp_path):
    result = aggregate(synthetic_summaries({"A": {"secbad_ppo": [1.0, 2.0, 3.0]}}), tmp_path, reps=100, plots=False)
    assert "overall" not in result and result["per_env"]["A"]["secbad_ppo"]["n_seeds"] == 3
    with pytest.raises(ValueError, match="variant: expected one of \\['default'\\], got 'x'"):
        aggregate(synthetic_summaries({"A": {"ppo": [1.0]}}), tmp_path, variant="x")


def test_a_shorter_budget_is_also_compared_at_its_own_step(tmp_path):
    rng = np.random.default_rng(1)
    summaries = synthetic_summaries({"A": {"secbad_ppo": [0.0] * 3, "recurrent_ppo": [0.0] * 2}, "B": {"ppo": [1.0]}})
    at_300k = {}
    for summary in summaries:
        steps = [100_000, 200_000, 300_000] + ([] if summary["algo"] == "recurrent_ppo" else [400_000, 1_000_000])
        summary["learning_curve"] = {"timesteps": steps, "returns": rng.normal(0, 10, len(steps)).tolist()}
        if summary["env_id"] == "A":
            at_300k.setdefault(summary["algo"], []).append(summary["learning_curve"]["returns"][2])
        if summary["algo"] == "recurrent_ppo":
            summary["n_timesteps"] = 300_000
    # a run whose evaluations fell elsewhere gives its last one before the shortest budget, and says so
    summaries[0]["learning_curve"]["timesteps"][2:4] = [250_000, 350_000]
    result = aggregate(summaries, tmp_path, reps=100, plots=False)["per_env_equal_budget"]
    assert list(result) == ["A"]  # B's runs share one budget
    assert result["A"]["budget"] == 300_000
    assert result["A"]["algos"]["secbad_ppo"]["steps"] == [250_000, 300_000, 300_000]
    for algo, values in at_300k.items():
        assert result["A"]["algos"][algo]["n_seeds"] == len(values)
        assert result["A"]["algos"][algo]["mean"][0] == pytest.approx(np.mean(values))
    share = (np.array(at_300k["secbad_ppo"])[:, None] > np.array(at_300k["recurrent_ppo"])[None, :]).mean()
    assert result["A"]["probability_of_improvement"]["recurrent_ppo"]["estimate"][0] == pytest.approx(share)
    assert result["A"]["probability_of_improvement"]["recurrent_ppo"]["verdict"] == "not resolved"
    assert result["A"]["probability_of_improvement"]["recurrent_ppo"]["p_greater"] == pytest.approx(
        mann_whitney_p(at_300k["secbad_ppo"], at_300k["recurrent_ppo"])
    )
    table = (tmp_path / "aggregate.md").read_text()
    assert has_row(table, "`recurrent_ppo`", "2", "300,000", f"{np.mean(at_300k['recurrent_ppo']):.2f} [")
    assert has_row(table, "`secbad_ppo`", "3", "250,000-300,000", "")


def test_comparison_gives_mean_and_std_over_seeds_per_variant(tmp_path):
    summaries = synthetic_summaries({"A": {"secbad_ppo": [1.0, 3.0]}})
    for summary, f1, delay in zip(summaries, (0.5, 0.7), (2.0, None)):
        summary["evaluation"].update(f1_effective=f1, mean_delay_effective=delay)
    other = synthetic_summaries({"A": {"secbad_ppo": [10.0]}})[0]
    other["variant"], other["key"] = "learned", "A/learned/secbad_ppo/seed0"
    rows = comparison(summaries + [other], tmp_path)
    assert rows["A/default/secbad_ppo"]["return_mean"] == {"mean": 2.0, "std": 1.0}
    assert rows["A/default/secbad_ppo"]["f1_effective"] == pytest.approx({"mean": 0.6, "std": 0.1})
    # a run with no detection has no delay: the mean is over the runs that have one
    assert rows["A/default/secbad_ppo"]["mean_delay_effective"] == {"mean": 2.0, "std": 0.0}
    assert rows["A/learned/secbad_ppo"]["n_seeds"] == 1 and rows["A/learned/secbad_ppo"]["f1_effective"] is None
    table = (tmp_path / "comparison.md").read_text()
    assert has_row(table, "A", "`default`", "`secbad_ppo`", "2", "2.00 ± 1.00", "0.60 ± 0.10", "2.00 ± 0.00", "-", "-")


def test_trend_over_variants_matches_a_direct_computation(tmp_path):
    rng = np.random.default_rng(1)
    by_variant = {
        "mean200": {
            "ppo": [0.0, 1.0, 2.0],
            "oracle_ppo": [10.0, 11.0, 12.0],
            "secbad_ppo": rng.normal(8, 1, 3),
            "varibad_ppo": rng.normal(8, 1, 3),
        },
        "mean20": {
            "ppo": [0.0, 1.0, 2.0],
            "oracle_ppo": [20.0, 21.0, 22.0],
            "secbad_ppo": rng.normal(8, 1, 3),
            "varibad_ppo": rng.normal(2, 0.5, 3),
        },
    }
    summaries = []
    for variant, algos in by_variant.items():
        for summary in synthetic_summaries({"A": algos}):
            summary["variant"], summary["key"] = variant, summary["key"].replace("/default/", f"/{variant}/")
            summaries.append(summary)
    result = trend(summaries, tmp_path, ["mean200", "mean20"], reps=300)
    per_env = result["per_env"]["A"]
    for variant, algos in by_variant.items():
        low, high = np.mean(algos["ppo"]), np.mean(algos["oracle_ppo"])
        for algo, values in algos.items():
            assert per_env["returns"][algo][variant]["mean"][0] == pytest.approx(np.mean(values))
            assert per_env["normalised"][algo][variant][0] == pytest.approx((np.mean(values) - low) / (high - low))
        share = (np.asarray(algos["secbad_ppo"])[:, None] > np.asarray(algos["varibad_ppo"])[None, :]).mean()
        assert per_env["focus_above"]["varibad_ppo"][variant]["estimate"][0] == pytest.approx(share)
    # varibad falls from mean200 to mean20 in every seed pair: p = 1/20 of a fall, which 3 seeds a
    # side cannot decide; ppo's identical seeds tie in every pair (1/2)
    change = per_env["change_from_first"]["varibad_ppo"]["mean20"]
    assert change["estimate"] == [0.0, 0.0, 0.0] and change["p_less"] == pytest.approx(0.05)
    assert change["verdict"] == "not resolved"
    assert per_env["change_from_first"]["ppo"]["mean20"]["estimate"][0] == pytest.approx(0.5)
    assert per_env["change_from_first"]["ppo"]["mean20"]["verdict"] == "not resolved"
    assert per_env["focus_above"]["varibad_ppo"]["mean20"]["p_greater"] == pytest.approx(0.05)
    # claims: focus above 3 others at 2 variants, 4 algorithms' changes, 2 on the normalised scale
    assert result["n_claims"] == 6 + 4 + 2
    # on each variant's own scale (its ppo and oracle_ppo): secbad's raw returns hold, but the
    # oracle doubles at mean20, so its normalised score falls in every seed pair
    normalised = {
        variant: (np.asarray(algos["secbad_ppo"]) - np.mean(algos["ppo"]))
        / (np.mean(algos["oracle_ppo"]) - np.mean(algos["ppo"]))
        for variant, algos in by_variant.items()
    }
    share = (normalised["mean20"][:, None] > normalised["mean200"][None, :]).mean()
    change = per_env["normalised_change_from_first"]["secbad_ppo"]["mean20"]
    assert change["estimate"][0] == pytest.approx(share) == 0.0 and change["p_less"] == pytest.approx(0.05)
    assert set(per_env["normalised_change_from_first"]) == {"secbad_ppo", "varibad_ppo"}  # not the references
    assert {path.name for path in tmp_path.iterdir()} == {"trend.md", "trend.json", "trend.png"}
    text = (tmp_path / "trend.md").read_text()
    assert (
        has_row(text, "`varibad_ppo`", "0.00 [0.00, 0.00] d ")
        and "not resolved" in text
        and "This page makes 12 claims" in text
    )
    assert "The same on the normalised scores (each variant's own `ppo` and `oracle_ppo`, which make no claim" in text
    with pytest.raises(
        ValueError,
        match=re.escape(
            "variants: expected two or more of ['mean20', 'mean200'], in order, got ['mean200', 'x'] (missing: ['x'])"
        ),
    ):
        trend(summaries, tmp_path, ["mean200", "x"])


def test_runs_of_two_grids_in_one_call_wait_for_the_model_they_evaluate(tmp_path, capsys, monkeypatch):
    """An evaluation-only run of one grid, started with the grid that trains its model, runs after
    that training (not first, when the model does not exist yet)."""
    shared = dict(envs=["SeCBAD-GridWorld-v0"], seeds=[0], eval_episodes=2, eval_freq=-1)
    trains = write_grid(
        tmp_path / "trains.yml",
        name="trains",
        algos=["ppo"],
        n_timesteps=512,
        results=str(tmp_path / "trains_results"),
        logs=str(tmp_path / "trains_logs"),
        variants={"default": {"hyperparams": {"n_envs": 2, "n_steps": 64, "batch_size": 64}}},
        **shared,
    )
    evaluates = write_grid(
        tmp_path / "evaluates.yml",
        name="evaluates",
        algos=["ppo"],
        results=str(tmp_path / "evaluates_results"),
        logs=str(tmp_path / "evaluates_logs"),
        variants={"reused": {"models_from": {"grid": "trains.yml", "variant": "default"}}},
        **shared,
    )
    monkeypatch.chdir(ROOT)
    assert main(["run", str(evaluates), str(trains), "--dry-run"]) == 0
    assert [line.split() for line in capsys.readouterr().out.splitlines()[:2]] == [
        ["to", "run", "SeCBAD-GridWorld-v0/reused/ppo/seed0"],
        ["to", "run", "SeCBAD-GridWorld-v0/default/ppo/seed0"],
    ]
    runs = load_grid(evaluates) + load_grid(trains)
    report = run_grid(runs, ROOT, num_cpus=2, progress=False, allow_dirty=True)
    assert report["failed"] == {} and sorted(report["finished"]) == sorted(run.key for run in runs)
    summary = json.loads(runs[0].summary_path(ROOT).read_text())
    assert summary["model_logs"] == str(tmp_path / "trains_logs") and summary["wall_time_s"]["train"] is None


def test_dry_run_estimates_the_training_left_from_finished_runs(tmp_path):
    grid = write_grid(
        tmp_path / "g.yml",
        algos=["ppo", "sac"],
        envs=["E"],
        seeds=[0, 1, 2],
        results=str(tmp_path / "r"),
        variants={"a": {}, "again": {"model_from": "a", "algos": ["ppo"]}},
    )
    runs = load_grid(grid)
    for run, wall in zip(
        [r for r in runs if r.variant == "a" and r.algo == "ppo" and r.seed < 2], ({"train": 3600.0}, {"train_total": 7200.0})
    ):
        run.summary_path(tmp_path).parent.mkdir(parents=True, exist_ok=True)
        run.summary_path(tmp_path).write_text(json.dumps({"wall_time_s": wall}))
    # left: ppo seed 2 (about 1.5 h, the mean of the two), sac x 3 (never finished), 3 evaluations
    assert remaining_time(runs, tmp_path) == (
        "2 finished, 7 to run (4 train); 1 of those have a finished run of the same algorithm, env and budget: "
        "about 1.5 h of one core for them"
    )


def test_a_grid_refuses_a_checkout_with_uncommitted_changes(tmp_path, monkeypatch, capsys):
    from sb3_secbad.experiments import runner

    grid = write_grid(tmp_path / "g.yml", algos=["ppo"], envs=["SeCBAD-GridWorld-v0"], seeds=[0], results=str(tmp_path / "r"))
    monkeypatch.setattr("sb3_secbad.provenance.code_commit", lambda: "abc123-dirty")
    assert main(["run", str(grid)]) == 2
    assert "the code runs at abc123-dirty (" in capsys.readouterr().err
    # a worker checks its own code too, before it writes anything
    monkeypatch.setattr(runner, "code_commit", lambda: "abc123-dirty")
    (run,) = load_grid(grid)
    with pytest.raises(RuntimeError, match="runs at abc123-dirty .*: commit its changes first, or pass --allow-dirty"):
        run_one(dataclasses.asdict(run), str(ROOT))
    assert not run.log_folder(ROOT).exists()


def test_a_grid_names_its_episode_set(tmp_path):
    """``episodes: test`` gives every run the test set's seeds and count (validation stays the default)."""
    from sb3_secbad.episodes import EPISODE_SETS

    base = dict(algos=["ppo"], envs=["SeCBAD-GridWorld-v0"], seeds=[0])
    (test_run,) = load_grid(write_grid(tmp_path / "t.yml", **base, episodes="test"))
    (default_run,) = load_grid(write_grid(tmp_path / "d.yml", **base))
    assert (test_run.eval_seed, test_run.eval_episodes) == EPISODE_SETS["test"] == (10000, 50)
    assert (default_run.eval_seed, default_run.eval_episodes) == EPISODE_SETS["validation"] == (100, 20)
    arguments = evaluate_arguments(test_run, tmp_path, tmp_path / "e.json")
    assert arguments[arguments.index("--seed") + 1] == "10000" and arguments[arguments.index("--n-episodes") + 1] == "50"


def test_an_installed_package_runs_a_one_run_grid_without_the_checkout(tmp_path):
    """The package installed into a folder of its own (not the checkout, not an editable link) runs
    a grid from a working directory that has no train.py, evaluate.py or zoo_configs/: the runs
    execute the package's modules, and the zoo entries ship with it."""
    import subprocess
    import sys

    target, work = tmp_path / "site", tmp_path / "work"
    work.mkdir()
    install = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target"]
    subprocess.run(install + [str(target), str(ROOT)], check=True, capture_output=True, cwd=tmp_path)
    assert (target / "sb3_secbad" / "zoo_configs" / "secbad_ppo.yml").is_file()
    grid = write_grid(
        work / "one.yml",
        name="one",
        algos=["secbad_ppo"],
        envs=["SeCBAD-GridWorld-v0"],
        seeds=[0],
        n_timesteps=512,
        eval_episodes=1,
        eval_freq=100000,
        checkpoint_freq=100000,
        results="results",
        logs="logs",
    )
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    environment["PYTHONPATH"] = str(target)  # ahead of the editable install's link to the checkout
    where = subprocess.run(
        [sys.executable, "-c", "import sb3_secbad, envs; print(sb3_secbad.__file__); print(envs.__file__)"],
        cwd=work,
        env=environment,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert all(pathlib.Path(path).is_relative_to(target) for path in where), where
    command = [sys.executable, "-m", "sb3_secbad.experiments", "run", str(grid), "--num-cpus", "1", "--allow-dirty"]
    result = subprocess.run(command, cwd=work, env=environment, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((work / "results" / "SeCBAD-GridWorld-v0" / "default" / "secbad_ppo" / "seed0.json").read_text())
    assert summary["eval_episodes"] == 1 and np.isfinite(summary["evaluation"]["return_mean"])
    # installed, the code has no commit: recorded as unknown (and run only with --allow-dirty)
    assert summary["evaluate_commit"] == "unknown" and summary["train_commits"] == ["unknown"]
    assert not (work / "train.py").exists() and not (work / "zoo_configs").exists()


def test_a_grid_on_two_nodes_survives_losing_one(tmp_path):
    """A simulated two-node Ray cluster (Ray's own ``Cluster``, one CPU a node) runs a grid of four
    short trainings; the second node is removed while its run trains. No finished summary is lost
    (the driver writes a summary only for a run that came back), the lost run is reported as
    failed, and running the grid again on what is left finishes it (the README's recipe: the
    runner joins a running cluster with ``address``)."""
    import threading

    import ray
    from ray.cluster_utils import Cluster

    grid = write_grid(
        tmp_path / "two.yml",
        name="two",
        algos=["ppo"],
        envs=["SeCBAD-GridWorld-v0"],
        seeds=[0, 1, 2, 3],
        n_timesteps=30000,
        eval_episodes=1,
        eval_freq=100000,
        checkpoint_freq=100000,
        results=str(tmp_path / "results"),
        logs=str(tmp_path / "logs"),
    )
    runs = load_grid(grid)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        second = cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, logging_level="ERROR")
        lost = threading.Event()

        def remove_when_both_train():
            # both nodes train once two run folders exist; then the second node goes
            while len(list((tmp_path / "logs").glob("*/*/*/seed*/train.log"))) < 2:
                if lost.wait(0.2):
                    return
            cluster.remove_node(second, allow_graceful=False)
            lost.set()

        remover = threading.Thread(target=remove_when_both_train, daemon=True)
        remover.start()
        first = run_grid(runs, ROOT, progress=False, allow_dirty=True)
        lost.set()
        remover.join()
        written = {run.key: run.summary_path(ROOT).read_text() for run in runs if run.summary_path(ROOT).exists()}
        assert sorted(first["finished"]) == sorted(written) and len(first["failed"]) >= 1
        assert len(first["finished"]) + len(first["failed"]) == len(runs)
        again = run_grid(runs, ROOT, progress=False, allow_dirty=True)
        assert sorted(again["skipped"]) == sorted(written) and again["failed"] == {}
        assert sorted(first["finished"] + again["finished"]) == sorted(run.key for run in runs)
        for key, text in written.items():  # what was finished stays as it was
            (run,) = [run for run in runs if run.key == key]
            assert run.summary_path(ROOT).read_text() == text
    finally:
        ray.shutdown()
        cluster.shutdown()


def test_a_page_names_the_episodes_its_numbers_come_from():
    from sb3_secbad.experiments.pages import episodes_line

    summaries = [
        {"eval_seed": 10000, "eval_episodes": 50},
        {"eval_seed": 10000, "eval_episodes": 50},
        {"eval_seed": 100, "eval_episodes": 20},
        {"eval_seed": 7, "eval_episodes": 3},
        {},
    ]
    assert episodes_line(summaries) == (
        "Evaluation episodes: not recorded: 1 runs, seeds 7-9 (no named set): 1 runs, "
        "test (seeds 10000-10049): 2 runs, validation (seeds 100-119): 1 runs."
    )


def test_a_variant_takes_the_algorithms_it_did_not_run_from_another(tmp_path):
    rng = np.random.default_rng(4)
    base = {"A": {algo: rng.normal(0, 10, 3) for algo in ("ppo", "oracle_ppo", "secbad_ppo")}}
    base["A"]["oracle_ppo"] += 40.0
    retrained = rng.normal(25, 5, 3)
    summaries = synthetic_summaries(base)
    for summary in synthetic_summaries({"A": {"secbad_ppo": retrained}}):
        summary["variant"], summary["key"] = "new", summary["key"].replace("/default/", "/new/")
        summaries.append(summary)
    result = aggregate(summaries, tmp_path, variant="new", reps=100, plots=False, others_from="default")
    # the same numbers as an aggregate of one variant holding the retrained secbad_ppo and the old references
    alone = aggregate(
        synthetic_summaries({"A": {**base["A"], "secbad_ppo": retrained}}), tmp_path / "alone", reps=100, plots=False
    )
    assert result["per_env"] == alone["per_env"]
    assert result["per_env"]["A"]["secbad_ppo"]["mean"][0] == pytest.approx(retrained.mean())
    assert (
        "Not retrained for this variant, the runs of variant `default`: `oracle_ppo` (3), `ppo` (3)."
        in (tmp_path / "aggregate_new.md").read_text()
    )
    with pytest.raises(ValueError, match=r"others_from: expected a variant other than 'new' of \['default', 'new'\], got 'x'"):
        aggregate(summaries, tmp_path, variant="new", plots=False, others_from="x")
    for summary in summaries:
        summary["eval_seed"] = 10000 if summary["variant"] == "new" else 100
    with pytest.raises(
        ValueError,
        match=r"others_from: A/default/ppo/seed0 was evaluated unlike A/new/secbad_ppo/seed0 \(eval_seed: 100 against 10000\)",
    ):
        aggregate(summaries, tmp_path, variant="new", plots=False, others_from="default")


def test_the_aggregate_command_fills_a_variant_from_another(tmp_path, capsys):
    summaries = synthetic_summaries({"A": {"ppo": [0.0, 1.0], "oracle_ppo": [10.0, 11.0], "secbad_ppo": [3.0, 4.0]}})
    for summary in synthetic_summaries({"A": {"secbad_ppo": [6.0, 7.0]}}):
        summaries.append({**summary, "variant": "new", "key": summary["key"].replace("/default/", "/new/")})
    for summary in summaries:
        path = tmp_path / "runs" / summary["key"].rsplit("/", 1)[0] / f"seed{summary['seed']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary))
    out = tmp_path / "out"
    assert main(["aggregate", str(tmp_path / "runs"), "--out", str(out), "--others-from", "default"]) == 2
    assert "--others-from: expected --variant too" in capsys.readouterr().err
    assert main(["aggregate", str(tmp_path / "runs"), "--out", str(out), "--variant", "new", "--others-from", "default"]) == 0
    result = json.loads((out / "aggregate_new.json").read_text())
    # secbad_ppo's new runs normalised between the default variant's references: (6.5 - 0.5) / 10
    assert result["per_env"]["A"]["secbad_ppo"]["n_seeds"] == 2 and sorted(result["per_env"]["A"]) == [
        "oracle_ppo",
        "ppo",
        "secbad_ppo",
    ]
    assert result["overall"]["secbad_ppo"]["mean"][0] == pytest.approx(0.6)
