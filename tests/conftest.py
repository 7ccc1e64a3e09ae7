"""Shared fixtures: the commands (train, evaluate, enjoy: :mod:`sb3_secbad.cli`) run in-process."""

import contextlib
import importlib
import io
import pathlib
from typing import Union

import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]


class CommandLine:
    """Calls a script's ``main(argv)`` in this process, in ``cwd``, with stdout and stderr captured:
    the scripts' own code paths without a cold interpreter (torch, SB3, rl-zoo3, MuJoCo) per call.
    ``tests/test_cli.py`` keeps one real subprocess per script."""

    @staticmethod
    def _call(script: str, arguments, cwd: Union[str, pathlib.Path]):
        module = importlib.import_module(f"sb3_secbad.cli.{pathlib.Path(script).stem}")
        out, err = io.StringIO(), io.StringIO()
        exit_code = None
        with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                module.main([str(argument) for argument in arguments])
            except SystemExit as exit_info:
                exit_code = exit_info.code
        return exit_code, out.getvalue(), err.getvalue()

    def run(self, script: str, *arguments, cwd: Union[str, pathlib.Path]) -> str:
        """Run ``script`` with ``arguments``; fail the test unless it succeeds; return its stdout."""
        code, out, err = self._call(script, arguments, cwd)
        assert code in (None, 0), f"{script} exited with {code!r}:\n{out[-3000:]}\n{err[-3000:]}"
        return out

    def fail(self, script: str, *arguments, cwd: Union[str, pathlib.Path]) -> str:
        """Run ``script`` expecting a clean exit with an error (no exception escapes: a traceback
        would); return the error's line."""
        code, _, err = self._call(script, arguments, cwd)
        assert code not in (None, 0), f"{script} {arguments} succeeded"
        return code if isinstance(code, str) else err.strip().splitlines()[-1]


@pytest.fixture(scope="session")
def cli() -> CommandLine:
    return CommandLine()


#: the torch devices the device tests run on: the CPU, and CUDA where a GPU is present
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
