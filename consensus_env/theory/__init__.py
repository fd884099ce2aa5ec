"""The quantities and conditions of sections III-IV of Li, Wu and Zhang.

Every function names the theorem or equation it implements.  Conditions
return a :class:`Condition` (``holds``, ``margin``, the numbers), never a bare
bool.  Inputs outside a theorem's assumptions raise :class:`ValueError` (or
:class:`TypeError` for a nonlinear ``f`` where a linear ``Sigma`` is needed),
naming the assumption.  These are the paper's *claims*; the verification suite
(:mod:`consensus_env.verify`) checks them against exact moments and Monte
Carlo.

Notation (section III): ``Lambda0 = diag(l_2..l_N)``, ``phi = [phi_2..phi_N]``,
``B_ij`` the ``N x N`` matrix with ``b_ii = -a_ij``, ``b_ij = a_ij`` (so
``B_ij x = a_ij e_i (x_j - x_i)``), one per directed channel ``e = (i <- j)``
with intensity ``Sigma_ji``; ``hat-lambda_min/max`` are the smallest/largest
eigenvalue moduli.

The package holds one module per part: :mod:`~consensus_env.theory.setting` (the
parsed setting and the assumption checks every theorem starts with),
:mod:`~consensus_env.theory.section3` (Theorems 3.1-3.2),
:mod:`~consensus_env.theory.section4_ms` (Theorems 4.1-4.2, Corollary 4.1 and its
remarks), :mod:`~consensus_env.theory.section4_as` (Theorems 4.3-4.4, Corollary 4.2)
and :mod:`~consensus_env.theory.two_agents` (the two-agent remark); every name is
served from here.
"""

from __future__ import annotations

from consensus_env.theory.section3 import (
    Theorem31,
    k_star_sigma_bar,
    psi_f,
    small_gain_bound,
    small_gain_condition,
    theorem_3_1,
)
from consensus_env.theory.section4_as import (
    MuResult,
    Theorem44,
    a_matrix,
    b_matrix_lk,
    corollary_4_2,
    lambda_k,
    mu,
    theorem_4_4,
)
from consensus_env.theory.section4_as import _noise_blocks as _noise_blocks
from consensus_env.theory.section4_ms import (
    Theorem41,
    asymptotic_steady_state_bound,
    b_matrix,
    corollary_4_1,
    k_star,
    phi_k,
    psi_k,
    reduced_channel_matrices,
    steady_state_coefficient,
    theorem_4_1,
    theorem_4_2,
)
from consensus_env.theory.setting import Assumptions as Assumptions
from consensus_env.theory.setting import Condition
from consensus_env.theory.setting import Setting as Setting
from consensus_env.theory.two_agents import TwoAgent, two_agent, two_agent_exact

__all__ = [
    "Condition",
    "MuResult",
    "Theorem31",
    "Theorem41",
    "Theorem44",
    "TwoAgent",
    "a_matrix",
    "asymptotic_steady_state_bound",
    "b_matrix",
    "b_matrix_lk",
    "corollary_4_1",
    "corollary_4_2",
    "k_star",
    "k_star_sigma_bar",
    "lambda_k",
    "mu",
    "phi_k",
    "psi_f",
    "psi_k",
    "reduced_channel_matrices",
    "small_gain_bound",
    "small_gain_condition",
    "steady_state_coefficient",
    "theorem_3_1",
    "theorem_4_1",
    "theorem_4_2",
    "theorem_4_4",
    "two_agent",
    "two_agent_exact",
]
