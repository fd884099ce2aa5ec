"""Verification suite: every claim of sections III-IV against exact moments or Monte Carlo.

Each check compares a *prediction* (a quantity of :mod:`consensus_env.theory`)
with a *measurement* (the exact second-moment engine
:mod:`consensus_env.exact.dense`, a closed form derived here, or Monte Carlo of
the one integrator with a standard error), and :func:`judge` turns the
numbers into a verdict -- ``holds``, ``holds but loose`` (with the ratio) or
``fails``.  No verdict is written by hand.

One module per job:

* :mod:`~consensus_env.verify.judge` -- :func:`judge`, :class:`Check`, :class:`CheckList`;
* :mod:`~consensus_env.verify.cases` -- the case catalogue, cases by name;
* :mod:`~consensus_env.verify.mean_square` and
  :mod:`~consensus_env.verify.almost_sure` -- the check recipes of the two
  theorem families; :mod:`~consensus_env.verify.oracles` -- the simulator and
  engine oracles and :func:`benchmark_moment_engine`;
* :mod:`~consensus_env.verify.report` -- :class:`VerificationReport`, the
  Markdown/JSON reports and the plots;
* :mod:`~consensus_env.verify.run` -- :func:`run_verification`
  (``consensus-env verify``), which writes ``report.md``, ``report.json`` and
  PNG plots.
"""

from __future__ import annotations

from consensus_env.verify.cases import Case, Catalogue, catalogue
from consensus_env.verify.judge import LOOSE_RATIO, RELATIONS, Z_FAIL, Check, CheckList, judge
from consensus_env.verify.oracles import benchmark_moment_engine
from consensus_env.verify.report import VerificationReport
from consensus_env.verify.run import run_verification

__all__ = [
    "LOOSE_RATIO",
    "RELATIONS",
    "Z_FAIL",
    "Case",
    "Catalogue",
    "Check",
    "CheckList",
    "VerificationReport",
    "benchmark_moment_engine",
    "catalogue",
    "judge",
    "run_verification",
]
