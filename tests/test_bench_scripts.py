"""The benchmark scripts' smoke modes run to the end and write what they say."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._interleave import flag_moved, interleaved_ratio  # noqa: E402


def test_bench_gpu_tiny_runs_on_the_cpu(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from benchmarks import bench_gpu

    out = bench_gpu.main(["--tiny", "--device", "cpu", "--rounds", "1", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "gpu.json").read_text())
    assert saved["machine"]["device"] == "cpu" and saved["machine"]["tiny"]
    assert [r["paths"] for r in out["simulator"]] == [64, 256]
    for row in out["simulator"] + out["vector_env"]:
        assert all(v is None or v > 0 for k, v in row.items() if k.endswith("_per_s"))
    assert isinstance(out["mappo"], dict) and out["mappo"]["frames"] > 0
    assert "# GPU path against the CPU" in (tmp_path / "gpu.md").read_text()


def test_interleaved_ratio_and_the_moved_flag() -> None:
    r = interleaved_ratio(
        lambda: sum(range(2000)), lambda: sum(range(1000)), number_a=20, number_b=20, rounds=5
    )
    assert r["ratio_min"] <= r["ratio"] <= r["ratio_max"] and r["rounds"] == 5
    assert r["spread"] == pytest.approx(r["ratio_max"] - r["ratio_min"])
    with pytest.raises(ValueError, match="rounds"):
        interleaved_ratio(lambda: None, lambda: None, number_a=1, number_b=1, rounds=3)
    assert not flag_moved(r, None)
    assert flag_moved({"ratio": 2.0, "spread": 0.1}, {"ratio": 1.0, "spread": 0.2})
    assert not flag_moved({"ratio": 1.15, "spread": 0.1}, {"ratio": 1.0, "spread": 0.2})


def test_bench_cold_start_runs_fresh_processes_and_writes_its_report(tmp_path: Path) -> None:
    from benchmarks import bench_cold_start

    out = bench_cold_start.main(["--rounds", "1", "--empty", "0", "--out", str(tmp_path)])
    this = out["results"]["this"]
    assert set(this) == {"commit", "warm", "warm, no bytecode cache"}
    for case in ("warm", "warm, no bytecode cache"):
        t = this[case]
        assert t["runs"] == 1 and t["total_s"]["median"] > 0
        assert "networkx" not in t["loaded"] and "scipy.sparse" not in t["loaded"]
    saved = json.loads((tmp_path / "bench_cold_start.json").read_text())
    assert saved["checkouts"] == ["this"]
    assert "| this | warm |" in (tmp_path / "bench_cold_start.md").read_text()
