"""The README's and the reference pages' Python examples run as written and show what they say;
their commands name files and ids that exist."""

import pathlib
import re

import numpy as np

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
DOCS = sorted((README.parent / "docs").glob("*.md"))


def test_readme_python_example_runs(capsys):
    blocks = [
        b for b in re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S) if "gaussian_segment_posterior" in b
    ]
    assert blocks, "README has no segment-posterior example"
    namespace = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)
    P = namespace["P"]
    assert P.shape == (150, 150)
    np.testing.assert_array_equal(P.argmax(axis=1)[88:93] + 1, [89, 90, 1, 2, 3])
    assert "[89 90  1  2  3]" in capsys.readouterr().out


def test_readme_every_python_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the quickstart saves a model
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 3
    for block in blocks:
        exec(compile(block, str(README), "exec"), {})
    assert (tmp_path / "secbad_grid.zip").exists()


def test_docs_python_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = [block for page in DOCS for block in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)]
    assert blocks, "the reference pages have no Python example"
    for block in blocks:
        exec(compile(block, "docs", "exec"), {})


def test_readme_links_reach_existing_files():
    for page in [README, *DOCS, *sorted((README.parent / "docs" / "results").glob("*/README.md"))]:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            assert (page.parent / target).exists(), (page, target)


def test_readme_commands_name_existing_files_and_ids():
    text = "\n".join(page.read_text() for page in [README, *DOCS])
    root = README.parent
    for script in set(re.findall(r"python ((?:examples|benchmarks)/\w+\.py|train\.py|evaluate\.py|enjoy\.py)", text)):
        assert (root / script).exists(), script
    import envs

    for env_id in set(re.findall(r"SeCBAD-\w+-v0", text)):
        assert env_id in envs.ENV_IDS, env_id


def test_readme_grid_sizes_and_times_match_the_committed_summaries():
    """The README's run counts and CPU hours of the main, segments and envcount grids are those of their summaries."""
    import json

    text = README.read_text()

    def summaries(page):
        return [json.loads(path.read_text()) for path in (README.parent / "docs/results" / page / "runs").rglob("*.json")]

    def hours(runs, **match):
        chosen = [run for run in runs if all(run[key] == value for key, value in match.items())]
        times = [run["wall_time_s"].get("train_total") or run["wall_time_s"]["train"] for run in chosen]
        return [t for t in times if t], sum(t for t in times if t) / 3600

    main = summaries("main")
    trained, total = hours(main)
    recurrent = hours(main, algo="recurrent_ppo")[1]
    sentence = f"| {len(main)} runs of 2 min to 2 h: {total:.0f} h of one core for the {len(trained)} that trained in the grid"
    assert sentence in text and f"(`recurrent_ppo`'s 12 are {recurrent:.0f} h of it)" in text
    assert max(trained) / 3600 <= 2.05 and min(trained) >= 120
    segments = summaries("segments")
    trained, total = hours(segments)
    assert f"| {len(trained)} trainings of 3-15 min (about {total:.0f} h of one core" in text
    envcount = summaries("envcount")
    trained, total = hours(envcount)
    shortest, longest = min(trained) / 60, max(trained) / 60
    assert f"| {len(trained)} trainings of {shortest:.1f}-{longest:.0f} min (about {total:.0f} h of one core" in text
