"""The open-problem section of the verification suite."""

import itertools
import json

import matplotlib

from consensus_env.verify import open_problems as op
from consensus_env.verify.judge import CheckList


def test_open_problem_checks_hold_and_curves_are_written(tmp_path):
    backend = matplotlib.get_backend()
    checks = CheckList()
    curves = op.check_open_problems(checks.add, True, 0)
    assert len(checks) >= 25
    bad = [
        (c.claim, c.case, c.predicted, c.measured, c.se) for c in checks if c.verdict == "fails"
    ]
    assert not bad, bad
    # every model has a Monte Carlo cross-check
    mc = {c.claim.split(":")[0] for c in checks if c.method.startswith("Monte Carlo")}
    assert {"discrete time", "link failures", "leader tracking", "delay"} <= mc
    files = op.write_open_problem_plots(tmp_path, curves)
    assert all(f.exists() and f.stat().st_size > 1000 for f in files)
    data = json.loads(op.write_open_problem_curves(tmp_path, curves).read_text())
    assert {"fading_received", "fading_unbiased", "quantizer", "link_failure", "delay"} <= set(
        data
    )
    # the thresholds of the received-fading chain, in units of eps p, grow with p
    fr = data["fading_received"]
    assert all(b["eps_c"] * b["p"] > a["eps_c"] * a["p"] for a, b in itertools.pairwise(fr))
    assert matplotlib.get_backend() == backend
