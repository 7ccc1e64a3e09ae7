"""Experiment grids on Ray and their statistics over seeds (``python -m sb3_secbad.experiments``).

- :mod:`~sb3_secbad.experiments.grid`: the YAML grid and the runs it expands to;
- :mod:`~sb3_secbad.experiments.runner`: every run a Ray task that trains with ``train.py`` and
  evaluates with ``evaluate.py``, resumable from the summaries it writes;
- :mod:`~sb3_secbad.experiments.aggregate`: rliable's interval estimates over the summaries, the
  exact tests of :mod:`~sb3_secbad.experiments.significance`, and the figures;
- :mod:`~sb3_secbad.experiments.pages`: the Markdown of the results pages, from what ``aggregate``
  computed (pandas DataFrames written with ``to_markdown``).

Ray and rliable are imported only where they are used (``pip install -e ".[experiments]"``).
"""

from sb3_secbad.experiments.grid import RunSpec, load_grid, read_summaries

__all__ = ["RunSpec", "load_grid", "read_summaries"]
