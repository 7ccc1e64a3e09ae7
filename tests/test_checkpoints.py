"""Resumable checkpoints: the callback's folder, its atomic replacement, and train.py continuing a
killed run for the steps that remain (step count, normaliser and learning curve carried on)."""

import json
import pickle

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_secbad import SeCBADPPO
from sb3_secbad.checkpoints import (
    ResumableCheckpointCallback,
    checkpoint_progress,
    checkpoint_train_seconds,
    find_checkpoint,
)
from sb3_secbad.experiments.grid import RunSpec
from sb3_secbad.experiments.runner import find_checkout, run_one

ROOT = find_checkout()
SMALL = ["-params", "n_envs:2", "n_steps:64", "batch_size:64", "normalize:'dict(norm_obs=False, norm_reward=True)'"]


def saved_normaliser(path) -> VecNormalize:
    """A saved VecNormalize's statistics (``VecNormalize.load`` needs an env to wrap)."""
    with open(path, "rb") as file:
        return pickle.load(file)


def test_callback_writes_model_normaliser_and_steps_and_replaces_them(tmp_path):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    callback = ResumableCheckpointCallback(100, tmp_path, "CartPole-v1")
    model.learn(320, callback=callback)
    # checkpoints at the first rollout starts with >= 100, >= 100 more steps: 128, 256 (64 a rollout)
    assert checkpoint_progress(tmp_path / "checkpoint" / "model.zip") == 256
    assert PPO.load(tmp_path / "checkpoint" / "model.zip").num_timesteps == 256
    saved = VecNormalize.load(str(tmp_path / "checkpoint" / "CartPole-v1" / "vecnormalize.pkl"), env)
    assert 256 <= saved.obs_rms.count <= 320 and not (tmp_path / "checkpoint.partial").exists()
    # a kill between moving the old folder aside and renaming the new one leaves .previous only
    (tmp_path / "checkpoint").rename(tmp_path / "checkpoint.previous")
    assert find_checkpoint(tmp_path) == tmp_path / "checkpoint.previous" / "model.zip"
    callback.save()
    assert find_checkpoint(tmp_path) == tmp_path / "checkpoint" / "model.zip"
    assert not (tmp_path / "checkpoint.previous").exists() and checkpoint_progress(find_checkpoint(tmp_path)) == 320
    # a model that is not a checkpoint has no progress: -i on it keeps rl-zoo3's meaning
    model.save(tmp_path / "final.zip")
    assert checkpoint_progress(tmp_path / "final.zip") is None
    assert checkpoint_train_seconds(tmp_path / "final.zip") is None
    # the wall time behind a checkpoint counts the parts before a resume in; unknown stays unknown
    for before, expected in ((100.0, (100.0, 160.0)), (None, None)):
        later = ResumableCheckpointCallback(64, tmp_path / str(before), "CartPole-v1", train_seconds_before=before)
        later.init_callback(model)
        seconds = checkpoint_train_seconds(later.save() / "model.zip")
        assert seconds is None if expected is None else expected[0] <= seconds < expected[1]
    with pytest.raises(ValueError, match="save_freq: expected an integer >= 1, got 0"):
        ResumableCheckpointCallback(0, tmp_path, "CartPole-v1")


def test_train_continues_a_checkpoint_for_the_remaining_steps(tmp_path, cli):
    grid = ["--env", "SeCBAD-GridWorld-v0", "-f", tmp_path, "--seed", "1", "--eval-freq", "-1"]
    cli.run("train.py", "--algo", "secbad_ppo", *grid, "-n", "512", "--checkpoint-freq", "200", *SMALL, cwd=tmp_path)
    first = tmp_path / "secbad_ppo" / "SeCBAD-GridWorld-v0_1"
    checkpoint = first / "checkpoint" / "model.zip"
    assert checkpoint_progress(checkpoint) == 256  # the rollout starts at >= 200 steps, then >= 456 (512 is the end)
    assert (first / "checkpoint" / "SeCBAD-GridWorld-v0" / "vecnormalize.pkl").is_file()
    stored = saved_normaliser(first / "checkpoint" / "SeCBAD-GridWorld-v0" / "vecnormalize.pkl")

    cli.run("train.py", "--algo", "secbad_ppo", *grid, "-n", "512", "-i", checkpoint, *SMALL, cwd=tmp_path)
    second = tmp_path / "secbad_ppo" / "SeCBAD-GridWorld-v0_2"
    resumed = json.loads((second / "resumed_from.json").read_text())
    seconds = checkpoint_train_seconds(checkpoint)
    assert seconds > 0
    assert resumed == {
        "checkpoint": str(checkpoint.resolve()),
        "num_timesteps": 256,
        "n_timesteps": 512,
        "train_seconds": seconds,
    }
    model = SeCBADPPO.load(second / "SeCBAD-GridWorld-v0.zip")
    assert model.num_timesteps == 512 and model._total_timesteps == 512  # 256 steps more, not 512
    continued = saved_normaliser(second / "SeCBAD-GridWorld-v0" / "vecnormalize.pkl")
    assert continued.ret_rms.count == pytest.approx(stored.ret_rms.count + 256)

    message = cli.fail("train.py", "--algo", "secbad_ppo", *grid, "-n", "256", "-i", checkpoint, *SMALL, cwd=tmp_path)
    assert f"-i {checkpoint}: the checkpoint has 256 steps, the budget -n only 256" in message
    message = cli.fail("train.py", "--algo", "ppo", *grid, "--checkpoint-freq", "-5", cwd=tmp_path)
    assert "--checkpoint-freq: expected env steps >= 0 (0: no checkpoint), got -5" in message


def test_grid_run_killed_part_way_goes_on_from_its_checkpoint(tmp_path):
    run = RunSpec(
        grid="tiny",
        algo="ppo",
        env_id="SeCBAD-GridWorld-v0",
        seed=0,
        variant="default",
        env_kwargs={},
        hyperparams={"n_envs": 2, "n_steps": 64, "batch_size": 64},
        eval_env_kwargs={},
        n_timesteps=1024,
        eval_episodes=2,
        eval_seed=100,
        eval_freq=320,
        results=str(tmp_path / "results"),
        logs=str(tmp_path / "logs"),
        checkpoint_freq=384,
    )
    first = run_one(vars(run).copy(), str(ROOT), allow_dirty=True)
    assert first["resumed_at_steps"] == [] and first["learning_curve"]["timesteps"] == [320, 640, 960]
    # as if killed after the checkpoint at 768: no final model; the next start continues from there
    folder = tmp_path / "logs" / run.key / "ppo" / "SeCBAD-GridWorld-v0_1"
    assert checkpoint_progress(folder / "checkpoint" / "model.zip") == 768
    (folder / "SeCBAD-GridWorld-v0.zip").unlink()
    data = dict(np.load(folder / "evaluations.npz"))
    data["results"][-1] = 1e6  # the evaluation after the checkpoint belongs to the lost branch
    np.savez(folder / "evaluations.npz", **data)
    second = run_one(vars(run).copy(), str(ROOT), allow_dirty=True)
    assert second["resumed_at_steps"] == [768]
    before = json.loads((folder / "checkpoint" / "progress.json").read_text())["train_seconds"]
    assert 0 < before < first["wall_time_s"]["train"]
    assert first["wall_time_s"]["train_total"] == first["wall_time_s"]["train"]
    assert second["wall_time_s"]["train_total"] == pytest.approx(before + second["wall_time_s"]["train"], abs=0.11)
    # evaluated at the steps of the uninterrupted run, though 768 is no multiple of 320
    assert second["learning_curve"]["timesteps"] == [320, 640, 960]
    assert second["learning_curve"]["returns"][:2] == first["learning_curve"]["returns"][:2]
    assert 1e6 not in second["learning_curve"]["returns"]
    assert (
        PPO.load(tmp_path / "logs" / run.key / "ppo" / "SeCBAD-GridWorld-v0_2" / "SeCBAD-GridWorld-v0.zip").num_timesteps
        == 1024
    )
    commands = [line for line in (tmp_path / "logs" / run.key / "train.log").read_text().splitlines() if line.startswith("$ ")]
    assert len(commands) == 2 and "-i" not in commands[0].split()
    assert f"-i {folder / 'checkpoint' / 'model.zip'} " in commands[1]


def test_checkout_commit_tells_a_clean_tree_from_a_dirty_one(tmp_path, monkeypatch):
    import subprocess

    from sb3_secbad import provenance
    from sb3_secbad.provenance import checkout_commit, code_commit, is_clean, record_train_commit, train_commits

    assert checkout_commit(tmp_path) == "unknown" and not is_clean("unknown")
    git = ["git", "-c", "user.email=t@example.com", "-c", "user.name=t"]
    subprocess.run(git + ["init", "-q"], cwd=tmp_path, check=True)
    (tmp_path / "a.txt").write_text("one")
    subprocess.run(git + ["add", "a.txt"], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-q", "-m", "one"], cwd=tmp_path, check=True)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert checkout_commit(tmp_path) == head and is_clean(head)
    (tmp_path / "untracked.txt").write_text("not part of the commit's code")
    assert checkout_commit(tmp_path) == head  # untracked files do not make it dirty
    (tmp_path / "a.txt").write_text("two")
    assert checkout_commit(tmp_path) == head + "-dirty" and not is_clean(head + "-dirty")
    # the code's commit: the checkout's where the package sits at its top, else unknown (a package
    # installed in a virtual environment inside some checkout is not that checkout's code)
    monkeypatch.setattr(provenance, "SOURCE_ROOT", (tmp_path / "venv" / "site-packages").resolve())
    (tmp_path / "venv" / "site-packages").mkdir(parents=True)
    assert code_commit() == "unknown"
    monkeypatch.setattr(provenance, "SOURCE_ROOT", tmp_path.resolve())
    assert code_commit() == head + "-dirty"
    # one line per training start
    run_folder = tmp_path / "logs" / "ppo" / "Env_1"
    record_train_commit(run_folder)
    subprocess.run(git + ["commit", "-q", "-am", "two"], cwd=tmp_path, check=True)
    second = record_train_commit(run_folder)
    assert train_commits(run_folder) == [head + "-dirty", second] and is_clean(second)
    assert train_commits(tmp_path / "nowhere") == []
