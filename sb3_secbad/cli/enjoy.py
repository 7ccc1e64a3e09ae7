"""Watch or replay a trained agent with rl-zoo3's own ``enjoy`` (our algorithms and envs registered).

    python enjoy.py --algo secbad_ppo --env SeCBAD-CheetahDir-v0 -f logs --exp-id 1 -n 1000 --no-render
    secbad-enjoy ...   (the console script, the same options)

For tables of returns and segment-detection metrics use ``evaluate.py``.
"""

from typing import List, Optional

from sb3_secbad.cli.train import register, run_zoo


def main(argv: Optional[List[str]] = None) -> None:
    """:param argv: the command's arguments (default: ``sys.argv[1:]``)"""
    register()
    from rl_zoo3.enjoy import enjoy

    run_zoo(enjoy, argv, with_config=False)


if __name__ == "__main__":
    main()
