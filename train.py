"""Train SeCBAD and its baselines with rl-zoo3 (every rl-zoo3 option works).

The command's code is :mod:`sb3_secbad.cli.train` (also the console script ``secbad-train``);
this file keeps ``python train.py ...`` working from the checkout, with the same options.
"""

from sb3_secbad.cli.train import main

if __name__ == "__main__":
    main()
