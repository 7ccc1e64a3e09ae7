"""The README's Python example runs as written and shows what it says."""

import pathlib
import re

import numpy as np

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    namespace = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)
    P = namespace["P"]
    assert P.shape == (150, 150)
    np.testing.assert_array_equal(P.argmax(axis=1)[88:93] + 1, [89, 90, 1, 2, 3])
    assert "[89 90  1  2  3]" in capsys.readouterr().out


def test_readme_every_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    for block in blocks:
        exec(compile(block, str(README), "exec"), {})
