"""Sweeps refuse, within seconds, what their Ray cluster cannot give.

Ray queues a request no node can satisfy (``num_cpus: 64``, ``num_gpus: 1``
on a machine without them) and waits forever; ``ray.init`` on an address
where nothing listens gave no error after two minutes.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from training import cli
from training.sweep_resources import check_address, check_cluster_fits
from training.sweeps.run import run_sweep
from training.sweeps.spec import parse_sweep

MC = {"kind": "montecarlo", "paths": 8, "horizon": 0.5, "dt": 0.05, "seed": 1}


def test_an_unreachable_address_is_refused_in_seconds(tmp_path: Path, capsys) -> None:
    pytest.importorskip("ray")
    sweep = tmp_path / "sweep.yml"
    sweep.write_text("name: s\nruns:\n  - {kind: montecarlo, paths: 8, horizon: 0.5}\n")
    out = tmp_path / "out"
    start = time.perf_counter()
    code = cli.main(["sweep", str(sweep), "--address", "127.0.0.1:1", "--out", str(out)])
    assert code != 0 and time.perf_counter() - start < 10
    err = capsys.readouterr().err
    assert "--address 127.0.0.1:1: no Ray cluster answers there" in err
    assert not out.exists()  # nothing written
    for bad in ("nohost", "host:port", "h:0"):
        with pytest.raises(ValueError, match="--address"):
            check_address(bad)
    check_address(None)
    check_address("auto")


def test_requests_no_node_has_are_refused_by_name() -> None:
    spec = parse_sweep({"runs": [{**MC, "num_cpus": 64}]})
    nodes = [{"CPU": 2.0, "memory": 1e9}]
    with pytest.raises(ValueError, match=r"asks for num_cpus: 64.*largest node .* has 2 CPUs"):
        check_cluster_fits(spec.runs, nodes)
    spec = parse_sweep({"runs": [{**MC, "num_gpus": 1}]})
    with pytest.raises(ValueError, match=r"asks for num_gpus: 1.*has 0 GPUs"):
        check_cluster_fits(spec.runs, nodes)
    # One node must hold the whole request: two nodes of 2 CPUs do not run a 3-CPU task.
    spec = parse_sweep({"runs": [{**MC, "num_cpus": 3}]})
    with pytest.raises(ValueError, match="num_cpus: 3"):
        check_cluster_fits(spec.runs, [{"CPU": 2.0}, {"CPU": 2.0}])
    check_cluster_fits(parse_sweep({"runs": [{**MC, "num_cpus": 2}]}).runs, nodes)


@pytest.mark.parametrize("request_", [{"num_cpus": 64}, {"num_gpus": 1}])
def test_a_local_ray_sweep_refuses_them_quickly(tmp_path: Path, request_: dict) -> None:
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    if ray.is_initialized():
        pytest.skip("a Ray instance of another test module is running")
    spec = parse_sweep({"runs": [{**MC, **request_}]})
    start = time.perf_counter()
    try:
        with pytest.raises(ValueError, match=f"asks for {next(iter(request_))}"):
            run_sweep(spec, tmp_path / "out", executor="ray", num_cpus=1, progress=False)
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert time.perf_counter() - start < 120  # Ray's own start-up; never a wait forever
