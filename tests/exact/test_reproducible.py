"""Same call, same bits: the exact moments do not depend on numpy's global generator,
do not advance it, and agree across processes."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from consensus_env.exact import dense as mom
from consensus_env.exact.reproducible import expm_multiply

ROOT = Path(__file__).resolve().parents[2]

# star4 with symmetric noise at an unstable gain: expm_multiply's Taylor degree then
# rests on randomised 1-norm estimates of powers of the operator.
_STAR = (
    "import numpy as np\n"
    "from consensus_env import HomogeneousNoise, make_network\n"
    "from consensus_env.exact.dense import MomentEngine\n"
    "star = MomentEngine(make_network('star', num_agents=4), "
    "HomogeneousNoise(0.9, 'symmetric'), 1)\n"
    "ring = MomentEngine(make_network('ring', num_agents=12), HomogeneousNoise(0.5), 1)\n"
    "ring.dense = False\n"
)
_PRINT = (
    "print(star.msd_matrix_free(star.gains(3.0), [0.5, 2.0, 7.0]).tobytes().hex())\n"
    "print(ring.stability(ring.gains(0.5)).abscissa.hex())\n"
)


def _engines() -> tuple[mom.MomentEngine, mom.MomentEngine]:
    scope: dict = {}
    exec(_STAR, scope)
    return scope["star"], scope["ring"]


def _calls() -> dict[str, Callable[[], np.ndarray]]:
    star, ring = _engines()
    k = star.gains(3.0)
    return {
        "msd_matrix_free": lambda: star.msd_matrix_free(k, [0.5, 2.0, 7.0]),
        "msd_dense": lambda: star.msd(k, [0.5, 2.0, 7.0]),
        "second_moment": lambda: star.second_moment(k, [2.0, 7.0]),
        "schedule_cost": lambda: np.array(star.schedule_cost([k, star.gains(0.5)], [2.0, 3.0])),
        "stability_matrix_free": lambda: np.array(ring.stability(ring.gains(0.5)).abscissa),
    }


def test_matrix_free_msd_does_not_depend_on_the_global_generator() -> None:
    star, _ = _engines()
    k = star.gains(3.0)
    seen = set()
    for seed in range(20):
        np.random.seed(seed)  # noqa: NPY002 -- the caller's global state under test
        seen.add(star.msd_matrix_free(k, [0.5, 2.0, 7.0]).tobytes())
    assert len(seen) == 1


def test_matrix_free_abscissa_is_the_same_bits_every_call() -> None:
    _, ring = _engines()
    assert not ring.dense
    got = {ring.stability(ring.gains(0.5)).abscissa.hex() for _ in range(3)}
    assert len(got) == 1


@pytest.mark.parametrize(
    "name", ["msd_matrix_free", "msd_dense", "second_moment", "schedule_cost"]
)
def test_the_caller_global_generator_is_left_alone(name: str) -> None:
    call = _calls()[name]
    np.random.seed(5)  # noqa: NPY002
    expected = np.random.random(4)  # noqa: NPY002
    np.random.seed(5)  # noqa: NPY002
    call()
    np.testing.assert_array_equal(np.random.random(4), expected)  # noqa: NPY002


def test_two_processes_give_the_same_bits() -> None:
    outs = [
        subprocess.run(
            [sys.executable, "-c", _STAR + _PRINT],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
            timeout=300,
        ).stdout
        for _ in range(2)
    ]
    star, ring = _engines()
    here = (
        star.msd_matrix_free(star.gains(3.0), [0.5, 2.0, 7.0]).tobytes().hex()
        + "\n"
        + ring.stability(ring.gains(0.5)).abscissa.hex()
        + "\n"
    )
    assert outs[0] == outs[1] == here


def test_expm_multiply_of_an_operator_needs_its_trace() -> None:
    op = spla.aslinearoperator(np.eye(3))
    with pytest.raises(ValueError, match="trace: expected tr A"):
        expm_multiply(op, np.ones(3))
    np.testing.assert_allclose(expm_multiply(op, np.ones(3), trace=3.0), np.full(3, np.e))
