"""Watch or replay a trained agent with rl-zoo3's own ``enjoy`` (our algorithms and envs registered).

The command's code is :mod:`sb3_secbad.cli.enjoy` (also the console script ``secbad-enjoy``);
this file keeps ``python enjoy.py ...`` working from the checkout, with the same options.
"""

from sb3_secbad.cli.enjoy import main

if __name__ == "__main__":
    main()
