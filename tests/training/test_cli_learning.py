"""CLI: the adaptive and safety-layer policies of ``consensus-env evaluate``."""

from __future__ import annotations

import json

from training.cli import main


def test_evaluate_adaptive_and_safe_policies(tmp_path):
    sc = tmp_path / "s.yaml"
    sc.write_text("preset: hetero_ring10\nhorizon: 0.5\nsubsteps: 5\n")
    rc = main(
        [
            "evaluate",
            "--scenario",
            str(sc),
            "--policies",
            "k_star",
            "adaptive_k_star",
            "adaptive_exact",
            "safe:fixed:6",
            "--episodes",
            "6",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert rc == 0
    rows = json.loads((tmp_path / "ev" / "results.json").read_text())["policies"]
    names = [r["policy"] for r in rows]
    assert names[1] == "adaptive k* (local σ̂_i)" and names[3] == "fixed k=6 + safety layer"
    assert all("return_cvar95" in r and "paired_boot_low" in r for r in rows)
