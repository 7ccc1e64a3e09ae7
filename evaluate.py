"""Evaluate saved agents on seeded episodes: returns, segment detection, a case-study plot, a video.

The command's code is :mod:`sb3_secbad.cli.evaluate` (also the console script ``secbad-evaluate``);
this file keeps ``python evaluate.py ...`` working from the checkout, with the same options.
"""

from sb3_secbad.cli.evaluate import main

if __name__ == "__main__":
    main()
