"""The study: the paper's experiments as specs of cells, committed summaries, a generated report.

* :mod:`~jaxnav.study.spec` — a spec (``studies/paper.yaml``) resolved into a tier's cells;
* :mod:`~jaxnav.study.cells` — train and evaluate one cell, write its summary
  (``results/<tier>/cells/<cell>.json``); the scripted baselines likewise;
* :mod:`~jaxnav.study.report` — ``RESULTS.md`` and figures from the summaries alone, with a
  verdict on each claim of the paper, put together from :mod:`~jaxnav.study.results` (look-ups,
  numbers, tests), :mod:`~jaxnav.study.tables`, :mod:`~jaxnav.study.claims` (the verdicts) and
  :mod:`~jaxnav.study.figures`.

``python study.py --spec studies/paper.yaml --tier default`` runs it.
"""

from jaxnav.study.spec import Cell, Plan, SpecError, load_spec, plan

__all__ = ["Cell", "Plan", "SpecError", "load_spec", "plan"]
