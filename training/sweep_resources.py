"""Sweeps refuse what their Ray cluster cannot give, within seconds.

Ray queues a task whose resource request no node can satisfy and waits for
the cluster to grow, without a word: a sweep asking for ``num_cpus: 64`` or
``num_gpus: 1`` on a machine without them would wait forever, and
``ray.init(address=...)`` on an address where nothing listens retries for
minutes.  :func:`check_address` tries a TCP connection first (a few seconds
at most) and :func:`check_cluster_fits` compares every run's request with
the largest node of the cluster that ``ray.init`` joined.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = ["check_address", "check_cluster_fits", "cluster_nodes"]

#: Seconds :func:`check_address` waits for a TCP connection.
CONNECT_TIMEOUT = 3.0


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a Ray address (``host:port``, ``ray://host:port``); None: ``auto``."""
    text = address.strip()
    if text in ("", "auto", "local"):
        return None
    if "://" in text:
        text = text.split("://", 1)[1]
    text = text.split("/", 1)[0]
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(
            f"--address {address!r}: expected host:port (or ray://host:port, or 'auto')"
        )
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"--address {address!r}: the port {port!r} is not a number") from None
    if not 0 < number < 65536:
        raise ValueError(f"--address {address!r}: the port must be in 1..65535, found {number}")
    return host.strip("[]"), number


def check_address(address: str | None, timeout: float = CONNECT_TIMEOUT) -> None:
    """Refuse a Ray address where nothing accepts a connection.

    Raises
    ------
    ValueError
        Naming the address and the reason (refused, timed out, unknown host).
    """
    if address is None:
        return
    if not isinstance(address, str):
        raise TypeError(f"address must be a string, found {type(address).__name__}")
    target = _host_port(address)
    if target is None:
        return
    try:
        with socket.create_connection(target, timeout=timeout):
            return
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise ValueError(
            f"--address {address}: no Ray cluster answers there ({why} within {timeout:g} s); "
            "start one (ray start --head) or leave --address out for a local instance"
        ) from None


def cluster_nodes() -> list[dict[str, float]]:
    """The resources (``CPU``, ``GPU``, ...) of each alive node of the joined Ray cluster."""
    import ray

    return [dict(n.get("Resources", {})) for n in ray.nodes() if n.get("Alive", True)]


def check_cluster_fits(runs: Iterable[Any], nodes: Sequence[Mapping[str, float]]) -> None:
    """Refuse a run whose ``num_cpus`` / ``num_gpus`` no single node has.

    A Ray task runs on one node, so the request must fit the largest node.

    Raises
    ------
    ValueError
        Naming the run, the resource, its request and what the cluster has.
    """
    most = {
        key: max((float(n.get(key, 0.0)) for n in nodes), default=0.0) for key in ("CPU", "GPU")
    }
    for run in runs:
        for key, attr, flag in (("CPU", "num_cpus", "CPUs"), ("GPU", "num_gpus", "GPUs")):
            want = float(getattr(run, attr))
            if want > most[key]:
                raise ValueError(
                    f"run {getattr(run, 'run_id', run)!r} asks for {attr}: {want:g}, but the "
                    f"largest node of this Ray cluster has {most[key]:g} {flag} "
                    f"({len(nodes)} node(s)); Ray would wait for it forever. Lower {attr} in "
                    "the sweep file or run on a cluster that has them"
                )
