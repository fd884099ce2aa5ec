"""Cold start of the default env: import, ``gym.make``, first reset and step, in fresh processes.

Each measurement is a new Python process running::

    import gymnasium as gym, numpy as np, consensus_env
    env = gym.make("consensus_env/GainTuning-v0")
    env.reset(seed=0); env.step(np.zeros(1, np.float32))

timed from before the first import to after the first step (the interpreter's
own start-up is reported apart).  Three cases, each in ``--rounds`` processes
(median and range; ``--empty`` processes for the last):

* ``warm``: the numba kernels and the bytecode (``.pyc``) of every module cached
  by an earlier process, as after ``pip install`` and one first run;
* ``warm, no bytecode cache``: the same with ``PYTHONDONTWRITEBYTECODE=1``, the
  checkout's modules compiled from source in every process (an environment that
  sets the variable, or a checkout that cannot write its ``__pycache__``);
* ``empty numba cache``: the first process after an install (the kernels compile).

With ``--anchor PATH`` (another checkout of the package) the two checkouts run
interleaved, A B then B A, each with its own numba and bytecode caches in a
temporary folder (``NUMBA_CACHE_DIR``, ``PYTHONPYCACHEPREFIX``: nothing is
written into either checkout), and each ratio is the median of the per-round
ratios.  Target: ``warm`` median <= 2 s.  Writes
``benchmarks/results/bench_cold_start.{json,md}``.

Usage::

    python benchmarks/bench_cold_start.py [--rounds 7] [--anchor ../main] [--empty 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._interleave import load_average  # noqa: E402

#: The child process; prints one JSON line.
CHILD = """
import time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np
import consensus_env
t1 = time.perf_counter()
env = gym.make("consensus_env/GainTuning-v0")
t2 = time.perf_counter()
env.reset(seed=0)
env.step(np.zeros(1, np.float32))
t3 = time.perf_counter()
import json, sys
heavy = ("scipy.sparse", "scipy.linalg", "networkx", "numba", "yaml")
print(json.dumps({
    "backend": env.unwrapped.backend, "import_s": t1 - t0, "make_s": t2 - t1,
    "first_reset_and_step_s": t3 - t2, "total_s": t3 - t0, "cpu_s": time.process_time(),
    "loaded": [m for m in heavy if m in sys.modules], "file": consensus_env.__file__,
}))
"""

#: Target of the warm-cache total (seconds).
TARGET_S = 2.0


def run_once(checkout: Path, numba_cache: Path, pycache: Path | None, cwd: Path) -> dict[str, Any]:
    """One fresh process of :data:`CHILD` on ``checkout``; its timings (seconds).

    ``pycache``: the folder of the bytecode cache (``PYTHONPYCACHEPREFIX``), or
    ``None`` for no bytecode cache at all (``PYTHONDONTWRITEBYTECODE=1``: the
    checkout's modules are compiled from source in every process, the
    installed packages' own ``.pyc`` files are read).
    """
    env = {**os.environ, "PYTHONPATH": str(checkout), "NUMBA_CACHE_DIR": str(numba_cache)}
    env.pop("PYTHONPYCACHEPREFIX", None)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if pycache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    t0 = time.perf_counter()
    proc = subprocess.run(  # run from ``cwd``: no checkout on sys.path but ``checkout``
        [sys.executable, "-c", CHILD],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(f"cold-start child failed on {checkout}:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if not out["file"].startswith(str(checkout)):
        raise RuntimeError(f"the child imported {out['file']}, not the checkout {checkout}")
    out["process_wall_s"] = wall
    return out


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median and range of each timing over ``runs``."""
    out: dict[str, Any] = {"runs": len(runs), "backend": runs[0]["backend"]}
    out["loaded"] = runs[0]["loaded"]
    for key in ("import_s", "make_s", "first_reset_and_step_s", "total_s", "cpu_s"):
        vals = np.array([r[key] for r in runs])
        out[key] = {
            "median": float(np.median(vals)),
            "min": float(vals.min()),
            "max": float(vals.max()),
        }
    walls = np.array([r["process_wall_s"] for r in runs])
    out["process_wall_s"] = {"median": float(np.median(walls)), "min": float(walls.min())}
    return out


def _ratio(a: list[dict[str, Any]], b: list[dict[str, Any]], of: str) -> dict[str, Any]:
    """Median and range of the per-round ratios of the totals."""
    r = np.array([x["total_s"] / y["total_s"] for x, y in zip(a, b, strict=True)])
    return {"of": of, "median": float(np.median(r)), "min": float(r.min()), "max": float(r.max())}


def _commit(checkout: Path) -> str:
    """The checkout's commit (short hash, ``+`` when its files differ from it), or ``unknown``."""
    try:
        head = subprocess.run(
            ["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(checkout), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+" if dirty else "")


#: The runs of a measurement: name -> (numba cache warm, bytecode cached).
CASES = {
    "warm": (True, True),
    "warm, no bytecode cache": (True, False),
    "empty numba cache": (False, True),
}


def measure(checkouts: dict[str, Path], rounds: int, empty: int, work: Path) -> dict[str, Any]:
    """Each case of :data:`CASES` per checkout, the checkouts interleaved (A B, B A, ...):
    ``rounds`` processes with a warm numba cache, with and without a bytecode cache,
    and ``empty`` with an empty numba cache."""
    names = list(checkouts)
    nb = {name: work / f"numba-{name}" for name in names}
    pyc = {name: work / f"pyc-{name}" for name in names}
    for name in names:  # warm the numba and bytecode caches, untimed
        run_once(checkouts[name], nb[name], pyc[name], work)
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {c: {n: [] for n in names} for c in CASES}
    for case, (warm_numba, bytecode) in CASES.items():
        for i in range(rounds if warm_numba else empty):
            for name in names if i % 2 == 0 else names[::-1]:
                cache = nb[name] if warm_numba else work / f"numba-empty-{name}-{i}"
                got = run_once(checkouts[name], cache, pyc[name] if bytecode else None, work)
                runs[case][name].append(got)
    out: dict[str, Any] = {name: {"commit": _commit(checkouts[name])} for name in names}
    for case, by_name in runs.items():
        for name, got in by_name.items():
            if got:
                out[name][case] = summary(got)
        if len(names) == 2 and by_name[names[0]]:
            out.setdefault("ratio", {})[case] = _ratio(
                by_name[names[0]], by_name[names[1]], f"{names[0]} / {names[1]}"
            )
    return out


def markdown(res: dict[str, Any]) -> str:
    """The report."""
    lines = [
        "# Cold start of the default env (fresh processes)",
        "",
        f"Load average before / after: {res['load_before']} / {res['load_after']}; "
        f"{res['rounds']} warm-cache processes per checkout and case, interleaved; "
        f"target: warm median total <= {TARGET_S:g} s (seconds; CPU: the process's own).",
        "",
        "| checkout | caches | import | make | first reset + step | total (median, range) "
        "| CPU | loaded |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for name in res["checkouts"]:
        for case in CASES:
            s = res["results"][name].get(case)
            if s is None:
                continue
            t = s["total_s"]
            lines.append(
                f"| {name} | {case} | {s['import_s']['median']:.2f} | "
                f"{s['make_s']['median']:.2f} | {s['first_reset_and_step_s']['median']:.2f} | "
                f"**{t['median']:.2f}** ({t['min']:.2f}-{t['max']:.2f}) | "
                f"{s['cpu_s']['median']:.2f} | {', '.join(s['loaded'])} |"
            )
    for case, r in res["results"].get("ratio", {}).items():
        lines.append("")
        lines.append(
            f"Ratio {r['of']} of the totals, {case}: {r['median']:.2f} "
            f"({r['min']:.2f}-{r['max']:.2f})."
        )
    first = res["results"][res["checkouts"][0]]["warm"]["total_s"]["median"]
    verdict = "met" if first <= TARGET_S else f"missed by {first - TARGET_S:.2f} s"
    lines += ["", f"Target (warm median <= {TARGET_S:g} s) for this checkout: {verdict}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7, help="warm processes per checkout")
    parser.add_argument("--anchor", type=Path, default=None, help="another checkout to compare")
    parser.add_argument("--empty", type=int, default=1, help="empty-cache processes per checkout")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, found {args.rounds}")
    checkouts = {"this": ROOT}
    if args.anchor is not None:
        checkouts["anchor"] = args.anchor.resolve()
    res: dict[str, Any] = {"checkouts": list(checkouts), "rounds": args.rounds}
    res["load_before"] = load_average()
    with tempfile.TemporaryDirectory() as work:
        res["results"] = measure(checkouts, args.rounds, args.empty, Path(work))
    res["load_after"] = load_average()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_cold_start.json").write_text(json.dumps(res, indent=2) + "\n")
    text = markdown(res)
    (args.out / "bench_cold_start.md").write_text(text)
    print(text)
    return res


if __name__ == "__main__":
    main()
