"""The integrator against independent oracles.

* a naive per-channel reference stepper (Python loops, written from the SDE);
* the exact Euler-Maruyama second-moment recursion in the full state space
  ``M <- Phi M Phi^T + h sum_c G_c M G_c^T`` built from dense matrices;
* the two-agent case, where the disagreement is an exact (discrete) geometric
  Brownian motion;
* conservation of the network average under symmetric coupling.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import consensus_env.sim.layouts as layouts
from consensus_env.model.network import Network, make_network
from consensus_env.model.noise import ChannelNoise, FunctionNoise, HomogeneousNoise, MatrixNoise
from consensus_env.sim.dynamics import ConsensusSDE, disagreement, simulate


# --------------------------------------------------------------- oracles
def naive_interval(
    net: Network,
    mats: np.ndarray,
    coupling: str,
    x: np.ndarray,
    gains: np.ndarray,
    normals: np.ndarray,
    dt: float,
    noise_scale: np.ndarray | None = None,
    drive: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Loop-by-loop EM of dx_i = K_i sum_j a_ij[(x_j - x_i) dt + Sigma_ji (x_j - x_i) dw_ji].

    gains: (B, N, n, n) per-agent gain matrices. Returns state and measurements.
    """
    x = x.astype(np.float64).copy()
    batch, _, n = x.shape
    substeps = normals.shape[0]
    h = dt / substeps
    links = {}
    for e in range(net.num_channels):
        i, j = int(net.receivers[e]), int(net.senders[e])
        links.setdefault((min(i, j), max(i, j)), len(links))
    meas = np.zeros((batch, net.num_channels, n))
    for s in range(substeps):
        new = x.copy()
        for b in range(batch):
            scale = 1.0 if noise_scale is None else noise_scale[b]
            for e in range(net.num_channels):
                i, j = int(net.receivers[e]), int(net.senders[e])
                c = e if coupling == "independent" else links[(min(i, j), max(i, j))]
                dw = np.sqrt(h) * normals[s, b, c]
                r = x[b, j] - x[b, i]
                m = r * h + scale * (mats[e] @ r) * dw
                meas[b, e] += m
                new[b, i] += gains[b, i] @ (net.weights[e] * m)
            if drive is not None:
                new[b] += drive[b] * h
        x = new
    return x, meas / dt


def full_state_operators(
    net: Network, mats: np.ndarray, coupling: str, gain: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray]]:
    """A and the G_c of dx = A x dt + sum_c G_c x dw_c (gain: (N, n, n) per agent)."""
    n_agents, n = net.num_agents, mats.shape[1]
    dim = n_agents * n
    a = np.zeros((dim, dim))
    g_by_c: dict[int, np.ndarray] = {}
    links: dict[tuple[int, int], int] = {}
    for e in range(net.num_channels):
        i, j = int(net.receivers[e]), int(net.senders[e])
        c = (
            e
            if coupling == "independent"
            else links.setdefault((min(i, j), max(i, j)), len(links))
        )
        w = net.weights[e]
        d = np.zeros((n, dim))  # r = x_j - x_i
        d[:, j * n : (j + 1) * n] += np.eye(n)
        d[:, i * n : (i + 1) * n] -= np.eye(n)
        rows = slice(i * n, (i + 1) * n)
        a[rows] += w * gain[i] @ d
        g = g_by_c.setdefault(c, np.zeros((dim, dim)))
        g[rows] += w * gain[i] @ mats[e] @ d
    return a, [g_by_c[c] for c in sorted(g_by_c)]


def em_moment_oracle(a, gs, x0, h, steps):
    """E[x_k x_k^T] of the EM recursion, k = 0..steps."""
    phi = np.eye(a.shape[0]) + h * a
    m = np.outer(x0, x0)
    out = [m]
    for _ in range(steps):
        m = phi @ m @ phi.T + h * sum(g @ m @ g.T for g in gs)
        out.append(m)
    return np.array(out)


# ----------------------------------------------------------------- tests
@pytest.fixture(params=["dense", "sparse"])
def layout(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run a test with the batch-major dense layout and the agent-major sparse one."""
    monkeypatch.setattr(layouts, "DENSE_AGENTS", 10**6 if request.param == "dense" else 0)
    return request.param


CASES = [
    ("ring-hom-ind", make_network("ring", num_agents=4), "hom", "independent", 1),
    ("star-chan-sym", make_network("star", num_agents=4), "chan", "symmetric", 1),
    ("path-mat-ind", make_network("path", num_agents=3), "mat", "independent", 2),
    (
        "weighted-mat-sym",
        Network.from_adjacency(np.array([[0, 2.0, 0.5], [2.0, 0, 1], [0.5, 1, 0]])),
        "mat",
        "symmetric",
        2,
    ),
]


def _noise(kind: str, net: Network, coupling: str, n: int):
    rng = np.random.default_rng(7)
    if kind == "hom":
        return HomogeneousNoise(0.3, coupling)
    if kind == "chan":
        sig = rng.uniform(0.1, 0.6, net.num_channels)
        if coupling == "symmetric":
            sig = 0.5 * (sig + sig[net.reverse_channels()])
        return ChannelNoise(sig, coupling)
    return MatrixNoise(rng.uniform(-0.4, 0.4, (net.num_channels, n, n)), coupling)


@pytest.mark.parametrize(
    ("label", "net", "kind", "coupling", "n"), CASES, ids=[c[0] for c in CASES]
)
@pytest.mark.parametrize(
    "gain_form",
    [
        "scalar",
        "path",
        "agent",
        "agent_row",
        "matrix",
        "path_matrix",
        "agent_matrix",
        "agent_matrix_row",
    ],
)
def test_integrator_matches_naive_reference(
    label, net, kind, coupling, n, gain_form, layout
) -> None:
    rng = np.random.default_rng(11)
    batch, n_agents = 3, net.num_agents
    noise = _noise(kind, net, coupling, n)
    sde = ConsensusSDE(net, noise, n)
    mats = sde.noise.linear_matrices()
    x = rng.standard_normal((batch, n_agents, n))
    normals = sde.draw_normals(rng, batch, 5)
    kwargs: dict = {}
    full = np.empty((batch, n_agents, n, n))
    if gain_form == "scalar":
        kwargs["gain"] = 0.7
        full[:] = 0.7 * np.eye(n)
    elif gain_form == "path":
        k = rng.uniform(0.2, 1.5, batch)
        # (batch,) is refused as ambiguous when batch == N: spelt (batch, 1) then.
        kwargs["gain"] = k if batch != n_agents else k[:, None]
        full[:] = k[:, None, None, None] * np.eye(n)
    elif gain_form == "agent":
        k = rng.uniform(0.2, 1.5, (batch, n_agents))
        kwargs["gain"] = k
        full[:] = k[:, :, None, None] * np.eye(n)
    elif gain_form == "agent_row":
        k = rng.uniform(0.2, 1.5, (1, n_agents))
        kwargs["gain"] = k
        full[:] = k[:, :, None, None] * np.eye(n)
    elif gain_form == "matrix":
        k = rng.uniform(-0.3, 1.0, (n, n))
        kwargs["gain_matrix"] = k
        full[:] = k
    elif gain_form == "path_matrix":
        k = rng.uniform(-0.3, 1.0, (batch, n, n))
        kwargs["gain_matrix"] = k if batch != n_agents else k[:, None]
        full[:] = k[:, None]
    elif gain_form == "agent_matrix_row":
        k = rng.uniform(-0.3, 1.0, (1, n_agents, n, n))
        kwargs["gain_matrix"] = k
        full[:] = k
    else:
        k = rng.uniform(-0.3, 1.0, (batch, n_agents, n, n))
        kwargs["gain_matrix"] = k
        full[:] = k
    scale = rng.uniform(0.5, 2.0, batch)
    drive = rng.standard_normal((batch, n_agents, n))
    res = sde.integrate(x, 0.3, normals, noise_scale=scale, drive=drive, measure=True, **kwargs)
    ref_x, ref_m = naive_interval(net, mats, coupling, x, full, normals, 0.3, scale, drive)
    np.testing.assert_allclose(res.state, ref_x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.measurements, ref_m, rtol=1e-12, atol=1e-12)
    assert not res.diverged.any()
    # Without measurements (and per-path scales) scalar noise takes the split form
    # -h L x + sum_e a_e sigma_e r_e dW_e of the same step.
    x_copy = x.copy()
    plain = sde.integrate(x, 0.3, normals, **kwargs)
    ref_plain, _ = naive_interval(net, mats, coupling, x, full, normals, 0.3)
    np.testing.assert_allclose(plain.state, ref_plain, rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(x, x_copy)  # the input state is not modified


def test_function_noise_matches_linear_equivalent(layout) -> None:
    net = make_network("ring", num_agents=5)
    lin = ConsensusSDE(net, HomogeneousNoise(0.4), 2)
    fun = ConsensusSDE(net, FunctionNoise(lambda r: 0.4 * r, sigma_bar=0.4), 2)
    rng = np.random.default_rng(3)
    x = rng.standard_normal((4, 5, 2))
    normals = lin.draw_normals(rng, 4, 7)
    a = lin.integrate(x, 0.5, normals, gain=1.1, measure=True)
    b = fun.integrate(x, 0.5, normals, gain=1.1, measure=True)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-13)
    np.testing.assert_allclose(a.measurements, b.measurements, rtol=1e-13)


@pytest.mark.parametrize(
    ("label", "net", "kind", "coupling", "n"), CASES, ids=[c[0] for c in CASES]
)
def test_monte_carlo_matches_em_second_moment(
    label, net, kind, coupling, n, layout, monte_carlo_z
) -> None:
    """z-test of E||delta_k||^2 and E||avg_k - avg_0||^2 against the exact EM recursion."""
    noise = _noise(kind, net, coupling, n)
    sde = ConsensusSDE(net, noise, n)
    mats = sde.noise.linear_matrices()
    k = 0.8
    x0 = np.random.default_rng(5).standard_normal((net.num_agents, n))
    h, steps, paths = 0.05, 40, 20000
    a, gs = full_state_operators(
        net, mats, coupling, np.broadcast_to(k * np.eye(n), (net.num_agents, n, n))
    )
    moments = em_moment_oracle(a, gs, x0.reshape(-1), h, steps)
    dim = net.num_agents * n
    pi = np.kron(np.eye(net.num_agents) - 1.0 / net.num_agents, np.eye(n))
    avg_op = np.kron(np.ones((1, net.num_agents)) / net.num_agents, np.eye(n))
    exact_msd = np.einsum("ij,kji->k", pi, moments)
    mean0 = avg_op @ x0.reshape(-1)
    exact_drift = np.array(
        [np.trace(avg_op @ m @ avg_op.T) - mean0 @ mean0 for m in moments]
    )  # E||avg_k||^2 - ||avg_0||^2 since E avg_k = avg_0 (martingale)
    res, idx, z, drift, se = monte_carlo_z(
        net, noise, k, exact_msd, n=n, x0=x0, h=h, steps=steps, paths=paths
    )
    assert np.all(np.abs(z[1:]) < 4.5), z
    assert res.msd[0] == pytest.approx(exact_msd[0])
    zd = (drift.mean(axis=0)[1:] - exact_drift[idx][1:]) / np.maximum(se[1:], 1e-300)
    if coupling == "symmetric" and kind != "mat":
        np.testing.assert_allclose(drift, 0.0, atol=1e-20)
    else:
        assert np.all(np.abs(zd) < 4.5), zd
    assert dim == moments.shape[1]


def test_two_agent_disagreement_is_discrete_gbm() -> None:
    """N = 2: d = x_1 - x_2 obeys d_{m+1} = d_m (1 - 2kh - k sigma sqrt(h) (z_12 + z_21))."""
    net = make_network("path", num_agents=2)
    sigma, k, h, steps = 0.6, 1.3, 0.01, 200
    sde = ConsensusSDE(net, HomogeneousNoise(sigma), 1)
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal((64, 2, 1))
    normals = sde.draw_normals(rng, 64, steps)
    res = sde.integrate(x0, h * steps, normals, gain=k)
    d0 = x0[:, 0, 0] - x0[:, 1, 0]
    factors = 1 - 2 * k * h - k * sigma * np.sqrt(h) * normals.sum(axis=2)
    np.testing.assert_allclose(
        res.state[:, 0, 0] - res.state[:, 1, 0], d0 * factors.prod(axis=0), rtol=1e-9
    )


def test_two_agent_log_disagreement_law() -> None:
    """Continuous limit: log(d_T/d_0) ~ N(-(2k + k^2 sigma^2) T, 2 k^2 sigma^2 T) (Ito GBM)."""
    net = make_network("path", num_agents=2)
    sigma, k, horizon = 0.5, 1.0, 1.0
    res = simulate(
        net,
        HomogeneousNoise(sigma),
        k,
        x0=np.array([[1.0], [-1.0]]),
        paths=8000,
        horizon=horizon,
        dt=1e-3,
        record_every=1000,
        seed=4,
    )
    logd = 0.5 * np.log(res.disagreement[:, -1] / res.disagreement[:, 0])
    mean, var = -(2 * k + k**2 * sigma**2) * horizon, 2 * k**2 * sigma**2 * horizon
    assert abs(logd.mean() - mean) < 4 * np.sqrt(var / 8000) + 2e-3  # + O(h) bias
    assert abs(logd.var() - var) < 4 * var * np.sqrt(2 / 8000) + 2e-3


def test_symmetric_coupling_conserves_average_on_every_path() -> None:
    net = make_network("watts_strogatz", num_agents=12, k=4, p=0.3, seed=2)
    for coupling, conserved in (("symmetric", True), ("independent", False)):
        res = simulate(
            net,
            HomogeneousNoise(0.8, coupling),
            0.9,
            state_dim=2,
            paths=64,
            horizon=2.0,
            dt=0.01,
            seed=1,
        )
        drift = np.abs(res.average_drift).max()
        if conserved:
            assert drift < 1e-12
        else:
            assert drift > 1e-3


def test_seed_reproducible_and_split_independent() -> None:
    net = make_network("ring", num_agents=6)
    noise = HomogeneousNoise(0.5)
    kw = dict(paths=300, horizon=1.0, dt=0.01, seed=9, block_paths=64)
    a = simulate(net, noise, 1.5, **kw)
    b = simulate(net, noise, 1.5, **kw)
    np.testing.assert_array_equal(a.disagreement, b.disagreement)
    c = simulate(net, noise, 1.5, chunk_paths=128, max_normals=5000, **kw)
    np.testing.assert_array_equal(a.disagreement, c.disagreement)
    np.testing.assert_array_equal(a.average, c.average)
    d = simulate(net, noise, 1.5, record_every=1, **kw)
    np.testing.assert_array_equal(a.disagreement[:, -1], d.disagreement[:, -1])
    e = simulate(net, noise, 1.5, **{**kw, "seed": 10})
    assert not np.array_equal(a.disagreement, e.disagreement)


def test_common_random_numbers_do_not_depend_on_gain() -> None:
    net = make_network("ring", num_agents=5)
    sde = ConsensusSDE(net, HomogeneousNoise(0.5))
    draws = []
    for gain in (0.1, 3.0):
        rng = np.random.default_rng(1)
        sde.step(np.ones((2, 5, 1)), 0.1, 10, rng, gain=gain)
        draws.append(rng.standard_normal())
    assert draws[0] == draws[1]


def test_divergence_flagged_never_nan(layout) -> None:
    net = make_network("ring", num_agents=5)
    sde = ConsensusSDE(net, HomogeneousNoise(0.5))
    rng = np.random.default_rng(0)
    x = rng.standard_normal((4, 5, 1))
    gain = np.array([1.0, -50.0, 1.0, 1e6])
    res = sde.step(x, 10.0, 200, rng, gain=gain, measure=True)
    np.testing.assert_array_equal(res.diverged, [False, True, False, True])
    assert np.all(np.isfinite(res.state)) and np.all(np.isfinite(res.measurements))
    np.testing.assert_array_equal(res.state[1], x[1])  # frozen at the interval start
    sim = simulate(net, HomogeneousNoise(0.5), -20.0, paths=8, horizon=20.0, dt=0.05, seed=0)
    assert sim.diverged.all() and np.isinf(sim.msd[-1])
    assert np.all(np.isfinite(sim.disagreement))


def test_float32_option_close_to_float64() -> None:
    net = make_network("ring", num_agents=6)
    kw = dict(paths=256, horizon=1.0, dt=0.01, seed=3)
    a = simulate(net, HomogeneousNoise(0.3), 1.0, **kw)
    b = simulate(net, HomogeneousNoise(0.3), 1.0, dtype=np.float32, **kw)
    assert b.msd[-1] == pytest.approx(a.msd[-1], rel=0.15)
    sde = ConsensusSDE(net, HomogeneousNoise(0.3), dtype=np.float32)
    out = sde.step(np.ones((2, 6, 1)), 0.1, 4, np.random.default_rng(0), gain=1.0)
    assert out.state.dtype == np.float32


def test_gain_schedule_and_per_path_gain() -> None:
    net = make_network("ring", num_agents=5)
    noise = HomogeneousNoise(0.0)
    x0 = np.random.default_rng(0).standard_normal((5, 1))
    sched = simulate(
        net,
        noise,
        lambda t: 1.0 if t < 0.5 else 0.0,
        x0=x0,
        paths=2,
        horizon=1.0,
        dt=0.01,
        record_every=10,
        seed=0,
    )
    # No noise: disagreement decays while k = 1 and then stays constant.
    assert sched.disagreement[0, 5] < sched.disagreement[0, 0]
    np.testing.assert_allclose(sched.disagreement[0, 5:], sched.disagreement[0, 5])
    per = simulate(net, noise, np.array([0.0, 1.0]), x0=x0, paths=2, horizon=1.0, dt=0.01, seed=0)
    assert per.disagreement[0, -1] == pytest.approx(per.disagreement[0, 0])
    assert per.disagreement[1, -1] < per.disagreement[1, 0]


def test_bad_inputs_rejected() -> None:
    net = make_network("ring", num_agents=5)
    sde = ConsensusSDE(net, HomogeneousNoise(0.5), 2)
    rng = np.random.default_rng(0)
    x = np.zeros((3, 5, 2))
    with pytest.raises(ValueError, match=r"\(batch, N, n\)"):
        sde.step(np.zeros((3, 4, 2)), 0.1, 2, rng, gain=1.0)
    with pytest.raises(ValueError, match="per-agent"):
        sde.step(x, 0.1, 2, rng, gain=np.ones(4))
    with pytest.raises(ValueError, match="NaN or inf"):
        sde.step(x, 0.1, 2, rng, gain=np.nan)
    with pytest.raises(ValueError, match="gain_matrix must have shape"):
        sde.step(x, 0.1, 2, rng, gain_matrix=np.eye(3))
    with pytest.raises(TypeError, match="exactly one"):
        sde.step(x, 0.1, 2, rng)
    with pytest.raises(ValueError, match="substeps"):
        sde.step(x, 0.1, 0, rng, gain=1.0)
    with pytest.raises(ValueError, match="dt must be > 0"):
        sde.step(x, 0.0, 2, rng, gain=1.0)
    with pytest.raises(ValueError, match="normals must have shape"):
        sde.integrate(x, 0.1, np.zeros((2, 3, 5)), gain=1.0)
    with pytest.raises(ValueError, match="noise is bound"):
        ConsensusSDE(net, HomogeneousNoise(0.5).bind(net, 1), 2)
    with pytest.raises(ValueError, match="dtype"):
        ConsensusSDE(net, HomogeneousNoise(0.5), dtype=np.int32)
    with pytest.raises(ValueError, match="x0 must have shape"):
        simulate(net, HomogeneousNoise(0.5), 1.0, x0=np.zeros((4, 1)))
    with pytest.raises(ValueError, match="per-path gain"):
        simulate(net, HomogeneousNoise(0.5), np.ones(3), paths=4)
    with pytest.raises(ValueError, match="horizon"):
        simulate(net, HomogeneousNoise(0.5), 1.0, horizon=-1.0)


@settings(max_examples=20, deadline=None)
@given(st.integers(3, 8), st.floats(0.05, 2.0), st.integers(0, 1000))
def test_noiseless_step_is_exact_laplacian_flow(n_agents: int, k: float, seed: int) -> None:
    """With sigma = 0 one EM substep is x <- (I - h k L) x and the average is conserved."""
    rng = np.random.default_rng(seed)
    adj = np.triu((rng.random((n_agents, n_agents)) < 0.4).astype(float), 1)
    adj[np.arange(n_agents - 1), np.arange(1, n_agents)] = 1.0  # a path keeps it connected
    net = Network.from_adjacency(adj + adj.T)
    sde = ConsensusSDE(net, HomogeneousNoise(0.0))
    x = rng.standard_normal((2, n_agents, 1))
    h = 0.01
    res = sde.step(x, h, 1, rng, gain=k)
    lap = net.laplacian(sparse=False)
    expected = x[..., 0] - h * k * x[..., 0] @ lap.T
    np.testing.assert_allclose(res.state[..., 0], expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(disagreement(res.state).mean(axis=1), 0.0, atol=1e-14)
