"""Train SeCBAD and its baselines with rl-zoo3 (every rl-zoo3 option works).

    python train.py --algo secbad_ppo --env SeCBAD-AntDir-v0
    python train.py --algo ppo --env SeCBAD-CheetahDir-v0 -n 200000 --seed 1 -P

Registers ``secbad_ppo``, ``varibad_ppo``, ``oracle_ppo`` (and rl-zoo3's own ``ppo``,
``recurrent_ppo``...) and the ``envs`` environments, adds our Optuna sampler, then runs
``rl_zoo3.train.train()``. Defaults added unless given: ``--conf-file zoo_configs/<algo>.yml`` and
``--gym-packages envs``. ``python -m rl_zoo3.train`` cannot do this: it parses its arguments before
any of our code is imported.
"""

import pathlib
import sys
from typing import List, Optional

CONFIGS = pathlib.Path(__file__).resolve().parent / "zoo_configs"


def zoo_arguments(argv: List[str], with_config: bool = True) -> List[str]:
    """``argv`` with our defaults for ``--conf-file`` (unless ``with_config`` is False) and
    ``--gym-packages`` when absent."""
    arguments = list(argv)
    algo = "ppo"
    for flag in ("--algo",):
        if flag in arguments and arguments.index(flag) + 1 < len(arguments):
            algo = arguments[arguments.index(flag) + 1]
    if with_config and not {"-conf", "--conf-file"} & set(arguments) and (CONFIGS / f"{algo}.yml").exists():
        arguments += ["--conf-file", str(CONFIGS / f"{algo}.yml")]
    if "--gym-packages" not in arguments:
        arguments += ["--gym-packages", "envs"]
    return arguments


def register() -> None:
    """Make rl-zoo3 know our algorithms and Optuna sampler."""
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS as ZOO_ALGOS

    import envs  # noqa: F401  (registers the environment ids)
    from sb3_secbad import ALGOS
    from sb3_secbad.tuning import SAMPLERS

    ZOO_ALGOS.update(ALGOS)
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)


def run_zoo(entry_point, argv: Optional[List[str]] = None, with_config: bool = True) -> None:
    """Run an rl-zoo3 entry point (which parses ``sys.argv``) on ``argv`` (default: this command's
    arguments) with our defaults. Bad input (an error raised while the run is set up: arguments,
    hyperparameters, env) ends in one line on stderr and exit status 2 instead of a traceback; an
    error raised once training has started keeps its traceback."""
    from rl_zoo3.exp_manager import ExperimentManager

    program, given = sys.argv[0], sys.argv
    sys.argv = [program] + zoo_arguments(sys.argv[1:] if argv is None else argv, with_config)
    original_learn = ExperimentManager.learn
    training = []

    def learn(self, model):
        training.append(True)
        return original_learn(self, model)

    ExperimentManager.learn = learn
    try:
        entry_point()
    except (ValueError, KeyError, TypeError, AssertionError, FileNotFoundError, AttributeError, ImportError) as error:
        if training:
            raise
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"{pathlib.Path(program).name}: error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        ExperimentManager.learn = original_learn
        sys.argv = given


def main(argv: Optional[List[str]] = None) -> None:
    """:param argv: the command's arguments (default: ``sys.argv[1:]``)"""
    register()
    from rl_zoo3.train import train

    run_zoo(train, argv)


if __name__ == "__main__":
    main()
