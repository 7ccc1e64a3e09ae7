"""train.py, evaluate.py and enjoy.py end to end on small budgets: in-process through the ``cli``
fixture (``main(argv)``), plus one real subprocess per script."""

import inspect
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml
from conftest import ROOT
from stable_baselines3 import PPO

import envs
from sb3_secbad import ALGOS as SECBAD_ALGOS
from sb3_secbad.cli.train import zoo_arguments
from sb3_secbad.provenance import checkout_commit

ALGOS = ["secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo", "oracle_ppo", "ppo", "recurrent_ppo"]
BELIEF_FAMILY = ("secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo")
SMALL = ["-params", "n_envs:2", "n_steps:64", "batch_size:64"]


def run_script(*arguments, cwd, **kwargs):
    """A real subprocess (the smoke test of a script as a command)."""
    result = subprocess.run(
        [sys.executable, *map(str, arguments)], cwd=cwd, capture_output=True, text=True, timeout=600, **kwargs
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def test_every_config_has_every_env():
    for algo in ALGOS:
        config = yaml.load((ROOT / "zoo_configs" / f"{algo}.yml").read_text(), Loader=yaml.UnsafeLoader)
        assert set(envs.ENV_IDS) <= set(config), (algo, set(envs.ENV_IDS) - set(config))
        for env_id in envs.ENV_IDS:
            assert config[env_id]["n_timesteps"] > 0
            if algo in BELIEF_FAMILY:
                assert config[env_id]["env_wrapper"] == "envs.PreviousRewardObservation"
            if algo == "oracle_ppo":
                assert config[env_id]["env_wrapper"] == "envs.OracleContextObservation"


def test_config_keys_are_zoo_keys_or_constructor_arguments():
    zoo_keys = {"n_timesteps", "policy", "normalize", "env_wrapper", "n_envs", "frame_stack", "callback", "vec_env_wrapper"}
    for algo in BELIEF_FAMILY:
        # a subclass's **kwargs go to its bases' constructors
        constructors = [klass.__init__ for klass in SECBAD_ALGOS[algo].__mro__ if "__init__" in vars(klass)]
        accepted = set().union(*(inspect.signature(init).parameters for init in constructors + [PPO.__init__]))
        config = yaml.load((ROOT / "zoo_configs" / f"{algo}.yml").read_text(), Loader=yaml.UnsafeLoader)
        for env_id, entry in config.items():
            assert set(entry) - zoo_keys <= accepted, (algo, env_id, set(entry) - zoo_keys - accepted)


def test_default_arguments():
    arguments = zoo_arguments(["--algo", "secbad_ppo", "--env", "SeCBAD-AntDir-v0"])
    assert arguments[-6:] == [
        "--conf-file",
        str(ROOT / "sb3_secbad" / "zoo_configs" / "secbad_ppo.yml"),
        "--gym-packages",
        "envs",
        "--num-threads",
        "1",
    ]
    assert zoo_arguments(["--algo", "ppo", "--conf-file", "x.yml", "--gym-packages", "envs"]).count("--conf-file") == 1
    given = zoo_arguments(["--algo", "ppo", "--num-threads", "2"])
    assert given.count("--num-threads") == 1 and given[given.index("--num-threads") + 1] == "2"


@pytest.fixture(scope="module")
def trained(tmp_path_factory, cli):
    logs = tmp_path_factory.mktemp("logs")
    for algo in ALGOS:
        cli.run(
            "train.py",
            "--algo",
            algo,
            "--env",
            "SeCBAD-GridWorld-v0",
            "-n",
            "256",
            "-f",
            logs,
            "--seed",
            "1",
            "--eval-freq",
            "-1",
            "--save-freq",
            "128",
            *SMALL,
            cwd=logs,
        )
    return logs


def test_training_runs_on_one_torch_thread_unless_told(tmp_path, cli, monkeypatch):
    """Torch's thread count inside ``learn`` of a training started the README's way is 1, whatever
    the process had before; ``--num-threads N`` overrides it; evaluate.py sets 1 too."""
    secbad = SECBAD_ALGOS["secbad_ppo"]
    seen = []

    def recording_learn(model, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return original_learn(model, *args, **kwargs)

    original_learn = secbad.learn
    monkeypatch.setattr(secbad, "learn", recording_learn)
    before = torch.get_num_threads()
    try:
        grid = ["--algo", "secbad_ppo", "--env", "SeCBAD-GridWorld-v0", "-n", "128", "--eval-freq", "-1", *SMALL]
        torch.set_num_threads(2)
        cli.run("train.py", *grid, "-f", tmp_path / "default", cwd=tmp_path)
        cli.run("train.py", *grid, "-f", tmp_path / "two", "--num-threads", "2", cwd=tmp_path)
        assert seen == [1, 2]
        torch.set_num_threads(2)
        model = tmp_path / "default" / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
        evaluation = ["--model", f"secbad_ppo:{model}", "--env", "SeCBAD-GridWorld-v0", "--n-episodes", "1"]
        cli.run("evaluate.py", *evaluation, cwd=tmp_path)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_train_writes_zoo_layout(trained):
    for algo in ALGOS:
        run_dir = trained / algo / "SeCBAD-GridWorld-v0_1"
        assert (run_dir / "SeCBAD-GridWorld-v0.zip").exists(), algo
        assert (run_dir / "SeCBAD-GridWorld-v0" / "config.yml").exists()
        assert (run_dir / "train_commit.txt").read_text().split() == [checkout_commit(ROOT)]  # one training start
        assert list(run_dir.glob("rl_model_*_steps.zip")), algo


def test_evaluate_with_a_codebook(trained, tmp_path, cli):
    """``--codebook K`` gives each SeCBAD-family model a codebook from its own episodes (recorded in the
    JSON); a model without a belief, or a negative size, is a one-line error."""
    run = trained / "{}" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    common = ("--env", "SeCBAD-GridWorld-v0", "--n-episodes", "1")
    model = f"--model=secbad_ppo:{str(run).format('secbad_ppo')}"
    cli.run("evaluate.py", model, *common, "--codebook", "8", "--json", tmp_path / "r.json", cwd=tmp_path)
    assert json.loads((tmp_path / "r.json").read_text())["codebook"] == 8
    assert cli.fail("evaluate.py", f"--model=ppo:{str(run).format('ppo')}", *common, "--codebook", "8", cwd=tmp_path) == (
        "--codebook: a SeCBAD-family model has a codebook, got PPO"
    )
    assert cli.fail("evaluate.py", model, *common, "--codebook", "-1", cwd=tmp_path) == (
        "--codebook: expected a number of latents >= 0 (0: none), got -1"
    )


def test_evaluate_compares_models_on_the_same_seeds(trained, tmp_path, cli):
    models = [
        f"--model={algo}:{trained / algo / 'SeCBAD-GridWorld-v0_1' / 'SeCBAD-GridWorld-v0.zip'}"
        for algo in ("secbad_ppo", "varibad_ppo", "fans_ppo", "ppo")
    ]
    output = cli.run(
        "evaluate.py",
        *models,
        "--env",
        "SeCBAD-GridWorld-v0",
        "--n-episodes",
        "2",
        "--seed",
        "3",
        "--json",
        tmp_path / "r.json",
        "--plot",
        tmp_path / "case.png",
        "--markdown",
        tmp_path / "t.md",
        cwd=tmp_path,
    )
    results = json.loads((tmp_path / "r.json").read_text())["results"]
    assert set(results) == {"secbad_ppo", "varibad_ppo", "fans_ppo", "ppo"}
    detection = {"f1", "mean_delay", "false_alarms_per_100", "map_accuracy"}
    assert detection | {f"{key}_effective" for key in detection} <= set(results["secbad_ppo"])
    assert "f1" not in results["ppo"] and len(results["ppo"]["returns"]) == 2
    assert (tmp_path / "case.png").stat().st_size > 10_000
    assert "G* acc" in output and "F1 eff" in output
    table = (tmp_path / "t.md").read_text().splitlines()
    assert table[2] == "| model | return | std | F1 eff | F1 all | delay | FA/100 | G* acc |"
    assert (
        table[4].startswith("| `secbad_ppo` | ")
        and table[7].startswith("| `ppo` | ")
        and table[7].endswith("| - | - | - | - | - |")
    )
    assert table[4].split(" | ")[1] == f"{results['secbad_ppo']['return_mean']:.2f}"


def test_evaluate_names_every_model_apart():
    from sb3_secbad.cli.evaluate import model_names

    a, b = pathlib.Path("runs/a/SeCBAD-AntDir-v0.zip"), pathlib.Path("runs/b/SeCBAD-AntDir-v0.zip")
    assert model_names([("secbad_ppo", a), ("ppo", b), ("gcc", None)]) == ["secbad_ppo", "ppo", "gcc"]
    assert model_names([("secbad_ppo", a), ("secbad_ppo", a.with_name("best_model.zip"))]) == [
        "secbad_ppo:SeCBAD-AntDir-v0",
        "secbad_ppo:best_model",
    ]
    # the same file name in two runs (the zoo layout): the run folder tells them apart
    assert model_names([("secbad_ppo", a), ("secbad_ppo", b), ("ppo", b)]) == [
        "secbad_ppo:a/SeCBAD-AntDir-v0",
        "secbad_ppo:b/SeCBAD-AntDir-v0",
        "ppo:b/SeCBAD-AntDir-v0",
    ]
    assert model_names([("ppo", a), ("ppo", a)]) == [f"ppo:{a} #1", f"ppo:{a} #2"]


def test_evaluate_labels_name_table_rows(trained, tmp_path, cli):
    from sb3_secbad.cli.evaluate import split_label

    assert split_label("unit=secbad_ppo:a/b.zip") == ("unit", "secbad_ppo:a/b.zip")
    assert split_label("secbad_ppo:runs/x=1/b.zip") == (None, "secbad_ppo:runs/x=1/b.zip")
    model = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    grid = ["--env", "SeCBAD-GridWorld-v0", "--n-episodes", "1"]
    output = cli.run(
        "evaluate.py", "--model", f"first=secbad_ppo:{model}", "--model", f"second=secbad_ppo:{model}", *grid, cwd=tmp_path
    )
    assert "\nfirst " in output and "\nsecond " in output
    message = cli.fail(
        "evaluate.py", "--model", f"same=secbad_ppo:{model}", "--model", f"same=ppo:{model}", *grid, cwd=tmp_path
    )
    assert "two models share a table name" in message


def test_evaluate_zoo_layout_best_and_checkpoint(trained, tmp_path, cli):
    cli.run(
        "evaluate.py",
        "-f",
        trained,
        "--algo",
        "recurrent_ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "--n-episodes",
        "1",
        cwd=tmp_path,
    )
    checkpoint = sorted((trained / "oracle_ppo" / "SeCBAD-GridWorld-v0_1").glob("rl_model_*_steps.zip"))[0]
    steps = checkpoint.stem.split("_")[2]
    cli.run(
        "evaluate.py",
        "-f",
        trained,
        "--algo",
        "oracle_ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "--exp-id",
        "1",
        "--load-checkpoint",
        steps,
        "--n-episodes",
        "1",
        cwd=tmp_path,
    )


def test_continue_training_from_a_trained_agent(trained, cli):
    agent = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    cli.run(
        "train.py",
        "--algo",
        "secbad_ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "-n",
        "128",
        "-f",
        trained,
        "-i",
        agent,
        "--eval-freq",
        "-1",
        *SMALL,
        cwd=trained,
    )
    assert (trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_2" / "SeCBAD-GridWorld-v0.zip").exists()


def test_optuna_study_in_shared_storage(tmp_path, cli):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    for _ in range(2):  # two "machines" add trials to one study
        cli.run(
            "train.py",
            "--algo",
            "secbad_ppo",
            "--env",
            "SeCBAD-GridWorld-v0",
            "-n",
            "256",
            "-f",
            tmp_path,
            "-optimize",
            "--n-trials",
            "1",
            "--n-jobs",
            "1",
            "--n-evaluations",
            "1",
            "--eval-episodes",
            "1",
            "--storage",
            storage,
            "--study-name",
            "shared",
            "--sampler",
            "random",
            "--pruner",
            "none",
            *SMALL,
            cwd=tmp_path,
        )
    import optuna

    assert len(optuna.load_study(study_name="shared", storage=storage).trials) == 2


def test_clear_errors(tmp_path, cli):
    assert "give --model ALGO:PATH" in cli.fail("evaluate.py", "--env", "SeCBAD-GridWorld-v0", cwd=tmp_path)
    assert "--env: expected one of" in cli.fail("evaluate.py", "--env", "Nope-v0", "--model", "ppo:x", cwd=tmp_path)


def test_rl_zoo_enjoy_runs_our_model(trained, cli):
    cli.run(
        "enjoy.py",
        "--algo",
        "secbad_ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "-f",
        trained,
        "--exp-id",
        "1",
        "-n",
        "50",
        "--no-render",
        cwd=trained,
    )


def test_bad_input_gives_one_line_errors(trained, tmp_path, cli):
    grid = ["--env", "SeCBAD-GridWorld-v0"]
    assert "invalid choice: 'nope'" in cli.fail("train.py", "--algo", "nope", *grid, cwd=tmp_path)
    assert "not found in gym registry" in cli.fail("train.py", "--algo", "ppo", "--env", "SeCBAD-Nope-v0", cwd=tmp_path)
    assert "unexpected keyword argument 'foo'" in cli.fail(
        "train.py", "--algo", "secbad_ppo", *grid, "-n", "64", "-f", tmp_path, "-params", "foo:1", cwd=tmp_path
    )
    bad_yaml = tmp_path / "bad.yml"
    bad_yaml.write_text("SeCBAD-GridWorld-v0:\n  policy: MlpPolicy\n  n_timesteps: 64\n  bogus_setting: 3\n")
    assert "unexpected keyword argument 'bogus_setting'" in cli.fail(
        "train.py", "--algo", "ppo", *grid, "-f", tmp_path, "--conf-file", bad_yaml, cwd=tmp_path
    )
    assert "model file not found" in cli.fail("evaluate.py", "--model", "ppo:missing.zip", *grid, cwd=tmp_path)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip")
    assert "cannot load" in cli.fail("evaluate.py", "--model", f"ppo:{corrupt}", *grid, cwd=tmp_path)
    grid_model = trained / "ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    existing = tmp_path / "keep.json"
    existing.write_text("keep")
    message = cli.fail(
        "evaluate.py", "--model", f"ppo:{grid_model}", "--env", "SeCBAD-CheetahVel-v0", "--json", existing, cwd=tmp_path
    )
    assert "trained on other spaces" in message
    assert existing.read_text() == "keep"


def test_evaluate_applies_saved_vec_normalize_statistics(tmp_path, cli):
    cli.run(
        "train.py",
        "--algo",
        "ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "-n",
        "256",
        "-f",
        tmp_path,
        "--eval-freq",
        "-1",
        *SMALL,
        "normalize:\"{'norm_obs': True, 'norm_reward': False}\"",
        cwd=tmp_path,
    )
    run_dir = tmp_path / "ppo" / "SeCBAD-GridWorld-v0_1"
    assert (run_dir / "SeCBAD-GridWorld-v0" / "vecnormalize.pkl").exists()
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_secbad.cli import evaluate

    run = evaluate.saved_hyperparams("ppo", "SeCBAD-GridWorld-v0", run_dir / "SeCBAD-GridWorld-v0.zip")
    env = evaluate.make_eval_env("SeCBAD-GridWorld-v0", *run)
    saved = pickle.loads((run_dir / "SeCBAD-GridWorld-v0" / "vecnormalize.pkl").read_bytes())
    assert isinstance(env, VecNormalize) and not env.training and not env.norm_reward
    np.testing.assert_array_equal(env.obs_rms.mean, saved.obs_rms.mean)
    assert saved.obs_rms.count > 100  # real statistics, not a fresh normaliser
    cli.run(
        "evaluate.py",
        "-f",
        tmp_path,
        "--algo",
        "ppo",
        "--env",
        "SeCBAD-GridWorld-v0",
        "--n-episodes",
        "1",
        cwd=tmp_path,
    )


def test_rtc_model_against_gcc_with_qoe(tmp_path, cli):
    cli.run(
        "train.py",
        "--algo",
        "secbad_ppo",
        "--env",
        "SeCBAD-RTC-v0",
        "-n",
        "256",
        "-f",
        tmp_path,
        "--seed",
        "1",
        "--eval-freq",
        "-1",
        *SMALL,
        cwd=tmp_path,
    )
    model = tmp_path / "secbad_ppo" / "SeCBAD-RTC-v0_1" / "SeCBAD-RTC-v0.zip"
    output = cli.run(
        "evaluate.py",
        "--model",
        "gcc",
        "--model",
        f"secbad_ppo:{model}",
        "--env",
        "SeCBAD-RTC-v0",
        "--n-episodes",
        "2",
        "--json",
        tmp_path / "r.json",
        "--plot",
        tmp_path / "case.png",
        cwd=tmp_path,
    )
    results = json.loads((tmp_path / "r.json").read_text())["results"]
    assert set(results) == {"gcc", "secbad_ppo"}
    for name in results:
        assert {"receive_kbps", "delay_ms", "loss_pct", "utilization_pct"} <= set(results[name])
        assert 0 < results[name]["receive_kbps"] < 8000 and results[name]["delay_ms"] >= 10
    assert "f1" in results["secbad_ppo"] and "f1" not in results["gcc"]
    assert "recv kbps" in output and (tmp_path / "case.png").stat().st_size > 10_000
    # the same through --algo, and the errors of a heuristic used where it does not apply
    cli.run("evaluate.py", "--algo", "gcc", "--env", "SeCBAD-RTC-v0", "--n-episodes", "1", cwd=tmp_path)
    assert "GCC controls the bitrate of SeCBAD-RTC-v0" in cli.fail(
        "evaluate.py", "--algo", "gcc", "--env", "SeCBAD-GridWorld-v0", cwd=tmp_path
    )
    assert "has nothing to render" in cli.fail(
        "evaluate.py",
        "--model",
        "gcc",
        "--env",
        "SeCBAD-RTC-v0",
        "--n-episodes",
        "1",
        "--video",
        tmp_path / "v.mp4",
        cwd=tmp_path,
    )


def test_scripts_run_as_commands(tmp_path):
    """One real process per script (the others run in-process): train.py, its one-line error on
    stderr with exit status 2, and enjoy.py; evaluate.py's is the video test."""
    grid = ["--env", "SeCBAD-GridWorld-v0", "-f", tmp_path]
    run_script(ROOT / "train.py", "--algo", "ppo", *grid, "-n", "128", "--eval-freq", "-1", *SMALL, cwd=tmp_path)
    assert (tmp_path / "ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip").exists()
    # one torch thread unless told otherwise: rl-zoo3 records the setting it trained with and applies it
    args = yaml.load(
        (tmp_path / "ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0" / "args.yml").read_text(), yaml.Loader
    )
    assert dict(args)["num_threads"] == 1
    run_script(ROOT / "enjoy.py", "--algo", "ppo", *grid, "--exp-id", "1", "-n", "20", "--no-render", cwd=tmp_path)
    failed = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--algo", "secbad_ppo", *map(str, grid), "-n", "64", "-params", "foo:1"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert failed.returncode == 2 and "Traceback" not in failed.stderr, failed.stderr[-2000:]
    assert failed.stderr.strip().splitlines()[-1].startswith("train.py: error: ")
    assert "unexpected keyword argument 'foo'" in failed.stderr


def test_video_of_a_mujoco_episode(tmp_path, cli):
    """With Mesa's EGL (software rendering, no GPU) the video is written; where no GL backend exists
    the command says so in one line."""
    import os

    import imageio

    cli.run(
        "train.py",
        "--algo",
        "ppo",
        "--env",
        "SeCBAD-CheetahDir-v0",
        "-n",
        "128",
        "-f",
        tmp_path,
        "--eval-freq",
        "-1",
        *SMALL,
        cwd=tmp_path,
    )
    arguments = [
        sys.executable,
        str(ROOT / "evaluate.py"),
        "-f",
        str(tmp_path),
        "--algo",
        "ppo",
        "--env",
        "SeCBAD-CheetahDir-v0",
        "--n-episodes",
        "1",
        "--video",
        str(tmp_path / "episode.mp4"),
        "--env-kwargs",
        "max_episode_steps:40",  # 40 rendered frames: software rendering is the slow part
    ]
    result = subprocess.run(
        arguments, cwd=tmp_path, capture_output=True, text=True, timeout=600, env={**os.environ, "MUJOCO_GL": "egl"}
    )
    if result.returncode == 0:
        frames = imageio.mimread(tmp_path / "episode.mp4", memtest=False)
        assert len(frames) == 40 and frames[0].ndim == 3 and frames[0].std() > 1  # a real picture, not a blank
    else:
        assert "Traceback" not in result.stderr
        assert "MuJoCo needs an offscreen GL backend" in result.stderr.strip().splitlines()[-1]


def test_errors_in_training_keep_their_traceback(monkeypatch, capsys, tmp_path):
    """A bad argument ends in one line (exit 2); an error raised once rl-zoo3's learn() has started
    is a bug or a failure of the run, and keeps its traceback."""
    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_secbad.cli.train import run_zoo

    monkeypatch.setattr(sys, "argv", ["train.py", "--algo", "ppo"])

    def bad_argument():
        raise ValueError("n_steps: expected an integer >= 1, got 0\nmore detail")

    with pytest.raises(SystemExit) as exit_info:
        run_zoo(bad_argument)
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == "train.py: error: n_steps: expected an integer >= 1, got 0\n"

    class FailingModel:
        env = type("Env", (), {"close": lambda self: None})()

        def learn(self, *args, **kwargs):
            raise ValueError("rollout observation['observation']: expected finite values, got nan at index (0, 3)")

    manager = ExperimentManager.__new__(ExperimentManager)
    manager.n_timesteps, manager.callbacks, manager.verbose, manager.trained_agent = 10, [], 0, ""
    manager.device, manager.log_interval, manager.tensorboard_log, manager.algo = "cpu", -1, None, "ppo"
    manager.log_folder, manager.env_name, manager.progress, manager.continue_training = "logs", None, False, False
    manager.save_path = str(tmp_path / "run")

    with pytest.raises(ValueError, match="expected finite values"):
        run_zoo(lambda: ExperimentManager.learn(manager, FailingModel()))
    assert ExperimentManager.learn.__name__ == "learn" and "run_zoo" not in ExperimentManager.learn.__qualname__
    # the training recorded the commit it started at, before it failed
    assert (tmp_path / "run" / "train_commit.txt").read_text().strip() == checkout_commit(ROOT)


def test_evaluate_on_a_shifted_env_with_env_kwargs(trained):
    """--env-kwargs reaches the evaluation env (rl-zoo3's syntax): fixed 10-step segments give 19
    changes per 200-step episode."""
    from sb3_secbad.cli.evaluate import main

    model = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    arguments = ["--model", f"secbad_ppo:{model}", "--env", "SeCBAD-GridWorld-v0", "--n-episodes", "2", "--seed", "4"]
    shifted = main(arguments + ["--env-kwargs", "segment_distribution:'fixed'", "segment_params:dict(length=10)"])
    assert shifted["secbad_ppo"]["n_changes"] == 2 * 19
    assert main(arguments)["secbad_ppo"]["n_changes"] < 2 * 19


def test_evaluate_load_kwargs_replace_the_models_likelihood_temperature(trained, tmp_path, monkeypatch):
    """--load-kwargs replaces attributes at load: the tempered trajectory posterior acts on
    other beliefs (other detections on the same seeded episodes), and a bad value is an error."""
    from sb3_secbad.cli import evaluate

    model = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    arguments = ["--model", f"secbad_ppo:{model}", "--env", "SeCBAD-GridWorld-v0", "--n-episodes", "2", "--seed", "4"]
    temperatures = []
    original_load = evaluate.load_model

    def load_model(algo, path, env, load_kwargs=None):
        loaded = original_load(algo, path, env, load_kwargs)
        temperatures.append(loaded.policy.make_estimator(1).likelihood_temperature)
        return loaded

    monkeypatch.setattr(evaluate, "load_model", load_model)
    # the exact hazard: this tiny model's G*_t changes under it (the constant one's does not)
    same = ["--load-kwargs", "trajectory_hazard:'same'"]
    plain = evaluate.main(arguments + same)["secbad_ppo"]
    tempered = evaluate.main(arguments + same + ["likelihood_temperature:0.05"])["secbad_ppo"]
    assert temperatures == [1.0, 0.05]
    assert (plain["n_detections"], plain["map_accuracy"]) != (tempered["n_detections"], tempered["map_accuracy"])
    with pytest.raises(SystemExit, match="likelihood_temperature: expected a number in"):
        evaluate.main(arguments + ["--load-kwargs", "likelihood_temperature:2.0"])


def test_evaluate_load_kwargs_that_need_the_env_get_it(trained):
    """``trajectory_hazard="effective"`` is derived from the env's segment process at load: the
    evaluation loads the model with the env it runs."""
    from sb3_secbad.cli import evaluate
    from sb3_secbad.inference import LengthDistributionHazard

    path = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    run = evaluate.saved_hyperparams("secbad_ppo", "SeCBAD-GridWorld-v0", path)
    env = evaluate.make_eval_env("SeCBAD-GridWorld-v0", *run)
    model = evaluate.load_model("secbad_ppo", path, env, {"trajectory_hazard": "effective"})
    assert isinstance(model.policy.make_estimator(1).hazard, LengthDistributionHazard)
    # the benchmarks' one call: the same model in the same env
    same, same_env = evaluate.load_with_env("secbad_ppo", "SeCBAD-GridWorld-v0", path, {"trajectory_hazard": "effective"})
    assert isinstance(same.policy.make_estimator(1).hazard, LengthDistributionHazard)
    assert same_env.observation_space == env.observation_space and same.observation_space == model.observation_space


def test_zero_action_reference_against_a_direct_rollout(tmp_path, cli):
    """``--model zero`` returns what the env gives to zero actions on the same seeded episodes."""
    import gymnasium as gym

    output = tmp_path / "zero.json"
    cli.run(
        "evaluate.py", "--model", "zero", "--env", "SeCBAD-CheetahVel-v0", "--n-episodes", "2", "--seed", "100",
        "--json", output, cwd=tmp_path,
    )  # fmt: skip
    written = json.loads(output.read_text())
    assert written["commit"] == checkout_commit(ROOT)  # the code that evaluated
    result = written["results"]["zero"]
    direct = []
    for seed in (100, 101):
        env = gym.make("SeCBAD-CheetahVel-v0")
        env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            total, done = total + reward, terminated or truncated
        direct.append(total)
    assert result["returns"] == pytest.approx(direct, rel=1e-5)
    message = cli.fail("evaluate.py", "--model", "zero", "--env", "SeCBAD-GridWorld-v0", "--n-episodes", "1", cwd=tmp_path)
    assert "--model zero: expected a Box action space holding 0, got Discrete" in message


def test_evaluate_on_a_named_episode_set(trained, tmp_path, cli):
    """``--episodes validation`` is seeds 100-119: the same returns as giving them, named in the JSON."""
    model = f"ppo:{trained / 'ppo' / 'SeCBAD-GridWorld-v0_1' / 'SeCBAD-GridWorld-v0.zip'}"
    common = ("--model", model, "--env", "SeCBAD-GridWorld-v0", "--deterministic")
    cli.run("evaluate.py", *common, "--episodes", "validation", "--json", tmp_path / "named.json", cwd=tmp_path)
    cli.run("evaluate.py", *common, "--seed", "100", "--n-episodes", "20", "--json", tmp_path / "given.json", cwd=tmp_path)
    named, given = (json.loads((tmp_path / f"{name}.json").read_text()) for name in ("named", "given"))
    assert (named["seed"], named["n_episodes"], named["episodes"]) == (100, 20, "validation")
    assert given["episodes"] == "validation"  # the same episodes are the same set
    assert named["results"]["ppo"]["returns"] == given["results"]["ppo"]["returns"]
    message = cli.fail("evaluate.py", *common, "--episodes", "test", "--seed", "3", cwd=tmp_path)
    assert "--episodes test: gives the seeds and the count; drop --seed and --n-episodes" in message


@pytest.mark.parametrize(
    "param, message",
    [
        ("top_k:0", "top_k: expected an integer >= 1 or None, got 0"),
        ("max_segment_length:-5", "max_segment_length: expected an integer >= 1 or None, got -5"),
        ("vae_updates:-1", "vae_updates: expected an integer >= 0, got -1"),
        ("kl_weight:-0.5", "kl_weight: expected a finite number >= 0, got -0.5"),
    ],
)
def test_belief_settings_are_checked_when_the_model_is_built(tmp_path, capsys, param, message):
    """Checked by the estimator only, these ended in a traceback from the first rollout (or, for
    ``vae_updates`` and ``kl_weight``, were never checked); now one line before training starts."""
    from sb3_secbad.cli import train

    arguments = ["--algo", "secbad_ppo", "--env", "SeCBAD-GridWorld-v0", "-n", "64", "-f", str(tmp_path), "-params", param]
    with pytest.raises(SystemExit) as exit_info:
        train.main(arguments)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error[-1].endswith(f": error: {message}") and not any("Traceback" in line for line in error)
    assert not list(tmp_path.rglob("train_commit.txt"))  # no training started


def benchmark_module(name):
    """A script of ``benchmarks/`` as a module (they are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_per_episode_rows_pool_to_the_summary_and_pair_with_themselves(trained):
    """``bench_detection_by_change.py``'s per-episode counts pooled as ``paired_detection_test.py``
    pools them give ``evaluate.py``'s detection metrics of the same episodes; a setting against
    itself differs under no flip (p = 1 both ways)."""
    from sb3_secbad.experiments.significance import paired_claim

    by_change = benchmark_module("bench_detection_by_change")
    paired = benchmark_module("paired_detection_test")
    path = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    result = by_change.measure_model("secbad_ppo", path, "SeCBAD-GridWorld-v0", 4, 100, 5, bound=False, hold_margin=0.5)
    for measured in (result, result["held"]):
        rows = np.array([[row[column] for column in paired.COLUMNS] for row in measured["episodes"]])
        assert rows.shape == (4, len(paired.COLUMNS))
        detection = measured["detection"]
        assert paired.pooled_f1(rows) == pytest.approx(detection["f1_effective"])
        assert paired.pooled_accuracy(rows) == pytest.approx(detection["map_accuracy_effective"])
        assert paired.pooled_false_alarms(rows) == pytest.approx(detection["false_alarms_per_100_effective"])
        assert rows[:, paired.CHANGES].sum() == detection["n_changes_effective"]
        assert sum(measured["map_errors"][name] for name in ("right", "late", "stale", "early")) == pytest.approx(1.0)
        far = measured["map_errors"]["stale_far"] + measured["map_errors"]["early_far"]
        assert far <= measured["map_errors"]["stale"] + measured["map_errors"]["early"] + 1e-12
        assert measured["map_errors"]["right"] == pytest.approx(detection["map_accuracy_effective"])
        # one misplacement margin per early-near step of the pooled episodes
        steps = rows[:, paired.STEPS].sum()
        assert measured["misplacement"]["n_steps"] == round(measured["map_errors"]["early_near"] * steps)
    assert paired.mean_return(rows) == pytest.approx(result["return_mean"])
    same = paired_claim(rows, rows, paired.pooled_f1)
    assert (same.p_greater, same.p_less) == (1.0, 1.0)


def test_bench_detection_by_change_records_each_model_path(trained, tmp_path, monkeypatch):
    """The benchmark's JSON names the model each labelled result measured (what the paired test pairs by)."""
    by_change = benchmark_module("bench_detection_by_change")
    path = trained / "secbad_ppo" / "SeCBAD-GridWorld-v0_1" / "SeCBAD-GridWorld-v0.zip"
    out = tmp_path / "by_change.json"
    argv = ["by_change", "--model", f"mine=secbad_ppo:{path}", "--env", "SeCBAD-GridWorld-v0", "--n-episodes", "1"]
    monkeypatch.setattr("sys.argv", argv + ["--no-bound", "--json", str(out)])
    by_change.main()
    assert json.loads(out.read_text())["results"]["mine"]["model"] == str(path.resolve())


def test_paired_detection_test_pairs_episodes_of_one_model_only(tmp_path, monkeypatch):
    """``paired_detection_test.py`` tests episode by episode only where both sides measured the same
    models: by the recorded model path, or a default ``ALGO:PATH`` label; two models under one bare
    label get the seed-level test alone."""
    paired = benchmark_module("paired_detection_test")
    assert paired.model_identity("secbad_ppo", {"model": "/runs/a.zip"}) == "/runs/a.zip"
    assert paired.model_identity("secbad_ppo:/runs/a.zip", {}) == "secbad_ppo:/runs/a.zip"
    assert paired.model_identity("secbad_ppo", {}) is None

    def saved(name, label, model, matched):
        episodes = [dict(n_changes=4, n_detections=4, n_matched=matched, n_steps=100, map_accuracy=0.9, **{"return": 1.0})]
        detection = {"f1_effective": matched / 4, "map_accuracy_effective": 0.9, "false_alarms_per_100_effective": 1.0}
        result = {"detection": detection, "episodes": episodes, "return_mean": 1.0}
        result["bound"] = {"detection": dict(detection, f1_effective=1.0), "episodes": episodes}
        if model is not None:
            result["model"] = model
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(dict(env="E", seed=100, n_episodes=1, tolerance=5, results={label: result})))
        return str(path)

    def run(a, b):
        out = tmp_path / "out.json"
        monkeypatch.setattr("sys.argv", ["paired", "--a", *a, "--b", *b, "--json", str(out)])
        paired.main()
        return json.loads(out.read_text())["rows"]

    one_model = [saved(f"a{i}", "secbad_ppo", f"/runs/{i}.zip", 3) for i in range(2)]
    other_option = [saved(f"b{i}", "secbad_ppo", f"/runs/{i}.zip", 2) for i in range(2)]
    assert all("episodes" in row for row in run(one_model, other_option))
    other_models = [saved(f"c{i}", "secbad_ppo", f"/runs/other{i}.zip", 2) for i in range(2)]
    unnamed = [saved(f"d{i}", "secbad_ppo", None, 2) for i in range(2)]
    for side in (other_models, unnamed):
        rows = run(one_model, side)
        assert all("episodes" not in row and "seeds" in row for row in rows)


def test_detection_goal_table_reads_the_goal_and_where_g_star_is_wrong():
    """``detection_goal_table.py``: the ratios and criteria of one result against hand-computed values,
    the map-error table's cells in MAP_ERROR_CLASSES order, and a JSON without map_errors refused."""
    goal_table = benchmark_module("detection_goal_table")

    def detection(f1, false_alarms, accuracy):
        return {"f1_effective": f1, "false_alarms_per_100_effective": false_alarms, "map_accuracy_effective": accuracy}

    bound_errors = {"right": 0.98, "late": 0.005, "stale": 0.015, "early": 0.0}
    result = {
        "detection": detection(0.855, 0.35, 0.86),
        "quartiles": [{"recall": 0.5}, {"recall": 0.9}],
        "return_mean": 165.0,
        "return_std": 8.0,
        "map_errors": {"right": 0.86, "late": 0.02, "stale": 0.1, "early": 0.02},
        "bound": {
            "detection": detection(0.95, 0.1, 0.98),
            "quartiles": [{"recall": 0.92}, {"recall": 1.0}],
            "map_errors": bound_errors,
        },
    }
    row = goal_table.goal_row(result)
    assert row["f1_ratio"] == pytest.approx(0.9) and row["map_ratio"] == pytest.approx(0.86 / 0.98)
    # the first quartile does not count (the bound's 0.92 < 0.95), the second does and is met; false
    # alarms 0.35 are within the bound's 0.1 + 0.3, 0.41 are not
    assert row["met"] == {"f1": True, "quartiles": True, "map": False, "false_alarms": True}
    result["detection"]["false_alarms_per_100_effective"] = 0.41
    assert not goal_table.goal_row(result)["met"]["false_alarms"]
    lines = goal_table.map_error_table([("model a", result)]).splitlines()
    assert lines[0] == "| model | G* right (bound's) | G* late (bound's) | G* stale (bound's) | G* early (bound's) |"
    assert lines[2] == "| model a | 0.860 (0.980) | 0.020 (0.005) | 0.100 (0.015) | 0.020 (0.000) |"
    # with the far parts in every JSON, two more columns
    result["map_errors"].update(stale_far=0.08, early_far=0.01)
    assert goal_table.map_error_table([("model a", result)]).splitlines()[0].endswith("| G* early (bound's) |")
    bound_errors.update(stale_far=0.01, early_far=0.0)
    lines = goal_table.map_error_table([("model a", result)]).splitlines()
    assert lines[0].endswith("| G* stale far: missed (bound's) | G* early far: false alarms (bound's) |")
    assert lines[2].endswith("| 0.020 (0.000) | 0.080 (0.010) | 0.010 (0.000) |")
    del result["bound"]["map_errors"]
    with pytest.raises(ValueError, match="model a: expected map_errors in the JSON"):
        goal_table.map_error_table([("model a", result)])


def test_gaussian_readings_are_named_and_kept_out_of_the_goal(tmp_path, capsys):
    """bench_detection_by_change prints which reading its bound is; detection_goal_table refuses a
    JSON whose bound is a Gaussian reading and reads one of the exact bound."""
    by_change, goal_table = benchmark_module("bench_detection_by_change"), benchmark_module("detection_goal_table")
    scored = {
        "recall": 0.9,
        "precision": 0.8,
        "n_changes": 4,
        "quartiles": [{"size_low": 0.2, "size_high": 1.0, "n_changes": 4, "recall": 0.9, "mean_delay": 1.0}],
        "detection": {
            "f1_effective": 0.85,
            "mean_delay_effective": 1.0,
            "false_alarms_per_100_effective": 0.2,
            "map_accuracy_effective": 0.9,
        },
        "map_errors": {"right": 0.9, "late": 0.05, "stale": 0.05, "early": 0.0, "stale_far": 0.01, "early_far": 0.0},
    }
    result = {**scored, "return_mean": 1.0, "return_std": 0.0, "bound": {**scored, "likelihood": "gaussian:0.15"}}
    by_change.print_summary("m", result, result["bound"])
    assert "  bound (gaussian:0.15 reading) on the same episodes: recall 0.90" in capsys.readouterr().out
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"results": {"m": result}}))
    with pytest.raises(ValueError, match="the goal is against the exact bound, and this bound is the 'gaussian:0.15' reading"):
        goal_table._result(path, held=False)
    result["bound"]["likelihood"] = "exact"
    path.write_text(json.dumps({"results": {"m": result}}))
    assert goal_table._result(path, held=False)["bound"]["likelihood"] == "exact"
    by_change.print_summary("m", result, result["bound"])
    assert "  bound on the same episodes" in capsys.readouterr().out


def test_config_callbacks_resolve_with_their_arguments():
    """Every callback a zoo entry names is importable and accepts the arguments the entry gives it."""
    from rl_zoo3.utils import get_callback_list

    for algo in ALGOS:
        config = yaml.load((ROOT / "zoo_configs" / f"{algo}.yml").read_text(), Loader=yaml.UnsafeLoader)
        for env_id, entry in config.items():
            if "callback" in entry:
                callbacks = get_callback_list({"callback": entry["callback"]})
                assert len(callbacks) == len(entry["callback"]), (algo, env_id)
    entry = yaml.load((ROOT / "zoo_configs" / "secbad_ppo.yml").read_text(), Loader=yaml.UnsafeLoader)["SeCBAD-AntDir-v0"]
    codebook = [c for c in get_callback_list({"callback": entry["callback"]}) if type(c).__name__ == "CodebookCallback"]
    # AntDir's chosen reading: the codebook on the Student-t decoders, 1.41 x as wide, the held MAP
    assert [c.size for c in codebook] == [1024] and entry["decoder_noise"] == "student_t"
    assert (entry["noise_scale"], entry["hold_margin"]) == (1.41, 0.5)
    # RTC's chosen reading: the Student-t decoders, 8 VAE updates, the held MAP (detection page)
    entry = yaml.load((ROOT / "zoo_configs" / "secbad_ppo.yml").read_text(), Loader=yaml.UnsafeLoader)["SeCBAD-RTC-v0"]
    assert (entry["decoder_noise"], entry["vae_updates"], entry["hold_margin"]) == ("student_t", 8, 0.5)
