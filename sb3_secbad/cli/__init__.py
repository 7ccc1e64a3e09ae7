"""The commands: ``train``, ``evaluate`` and ``enjoy`` (rl-zoo3 style), as modules of the package.

Each runs as ``python -m sb3_secbad.cli.<name>``, as the console script ``secbad-<name>`` and, from
the checkout, as ``python <name>.py`` (a thin file beside the package), all with the same options.
"""
