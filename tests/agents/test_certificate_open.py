"""The open-problem certificate: its maps against the models, switched moments, Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import Policy, StepContext
from agents.certificate_open import OpenProblemCertificate, open_certificate
from consensus_env.envs.action_gain import action_from_gain
from consensus_env.open_problems.delay import DelayedConsensus
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures
from consensus_env.scenario.spec import get_scenario
from training.evaluate import rollout

#: name -> scenario overrides; per-agent variants use the "gain" action mode.
CASES = {
    "leader": ("leader_ring10", {"leader": {"agent": 0, "velocity": 0.0}}),
    "leader_gains": (
        "leader_ring10",
        {"leader": {"agent": 3, "velocity": 0.0}, "action_mode": "gain"},
    ),
    "links_iid": ("link_failure_ring10", {}),
    "links_gains": (
        "link_failure_ring10",
        {"graph_params": {"num_agents": 6}, "action_mode": "gain", "gain_high": 4.0},
    ),
    "links_markov": (
        "link_failure_ring10",
        {"graph_params": {"num_agents": 6}, "link_failure": {"p": 0.7, "recover": 0.4}},
    ),
    "delay": ("delay_ring10", {}),
    "delay_gains": ("delay_ring10", {"action_mode": "gain"}),
}


def _scenario(case: str, **extra):
    name, over = CASES[case]
    return get_scenario(name, **{**over, **extra})


def _link_model(sc) -> LinkFailures:
    lf = sc.link_failure
    return LinkFailures(
        sc.build_network(),
        sc.build_noise(),
        lf["p"],
        recover=lf.get("recover"),
        dt=sc.control_interval,
        substeps=sc.substeps,
    )


def _mode_ops(cert: OpenProblemCertificate, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``F_m(k)`` (modes, d, d) and ``H_{m,c}(k)`` (modes, C, d, d) of every link mode."""
    mp = cert.maps
    a = np.einsum("ml,i,lipq->mpq", mp.modes, k, mp.a_links)
    g = np.einsum("i,icpq->cpq", k, mp.h_channels)
    up = mp.modes[:, mp.link_of]
    return np.eye(mp.dim) + mp.h * a, up[:, :, None, None] * g[None]


def _exact(cert: OpenProblemCertificate, sc, seq: np.ndarray, s0: np.ndarray) -> np.ndarray:
    """Exact ``E[X X^T]`` at the interval ends along the gain sequence ``seq`` (T, N):
    the model's moment recursion, mode-averaged (i.i.d.) or mode-conditioned (Markov)."""
    mp, out = cert.maps, [s0]
    if cert.weights is None:
        s = s0
        for k in seq:
            for _ in range(sc.substeps):
                s = mp.propagate(k, s)
            out.append(s)
        return np.array(out)
    lf = _link_model(sc)
    if cert.link_transition is None and np.all(seq == seq[:, :1]):
        ops = {k: lf.averaged_operator(k) for k in np.unique(seq[:, 0])}  # the model's T_bar
        for k in seq[:, 0]:
            out.append((ops[k] @ out[-1].ravel()).reshape(s0.shape))
        return np.array(out)
    q = cert.weights[:, None, None] * s0[None]
    for k in seq:
        f, g = _mode_ops(cert, k)
        for _ in range(sc.substeps):
            noise = (g @ q[:, None] @ g.transpose(0, 1, 3, 2)).sum(axis=1)
            q = f @ q @ f.transpose(0, 2, 1) + mp.h * noise
        if cert.link_transition is None:  # i.i.d.: every interval starts stationary
            q = cert.weights[:, None, None] * q.sum(axis=0)[None]
        else:
            q = lf._mix(q.reshape(q.shape[0], -1)).reshape(q.shape)
        out.append(q.sum(axis=0))
    return np.array(out)


def _extremes(cert: OpenProblemCertificate, sc, count: int, seed: int) -> np.ndarray:
    """Points on the boundary of C inside the box: the common interval's ends, and
    (per-agent scenarios) far rays from the centre cut at their largest step."""
    box = cert.interval_in_range()
    pts = [np.full(cert.num_agents, box.low), np.full(cert.num_agents, box.high)]
    if sc.action_mode != "gain":
        return np.array(pts)
    rng = np.random.default_rng(seed)
    lo, hi = cert.gain_range
    far = rng.uniform(lo, hi, (count, cert.num_agents))
    u = far - cert.centre
    u[:, ~cert.free] = 0
    t = cert.max_step(u, iterations=30)
    pts += list(cert.centre + t[:, None] * u)
    pts = np.array(pts)
    assert cert.contains(pts).all()
    return pts


def _initial(cert: OpenProblemCertificate, sc) -> np.ndarray:
    """``E[X_0 X_0^T / ||delta_0||^2]`` for i.i.d. normal states: ``I / d`` (for the delay
    the constant history ``1 1^T (x) I / d``)."""
    d = (sc.num_agents - 1) * sc.state_dim
    reps = cert.maps.dim // d
    return np.kron(np.ones((reps, reps)), np.eye(d) / d)


def test_maps_are_the_models_moment_recursions():
    rng = np.random.default_rng(0)
    # delay: one step of the augmented map against DelayedConsensus at a common gain
    sc = _scenario("delay")
    cert = open_certificate(sc)
    x = rng.standard_normal((cert.maps.dim, cert.maps.dim))
    s = x @ x.T
    dl = DelayedConsensus(sc.build_network(), sc.build_noise(), sc.delay_steps, h=sc.dt)
    np.testing.assert_allclose(cert.maps.propagate(np.full(10, 0.8), s), dl._apply(0.8, s))
    # links: the substeps of every mode, averaged, against the model's T_bar
    sc = _scenario("links_iid")
    cert = open_certificate(sc)
    s = np.eye(9) + 0.1 * np.ones((9, 9))
    seq = np.full((1, 10), 1.3)
    ours = _exact(cert, sc, seq, s)[-1]
    theirs = (_link_model(sc).averaged_operator(1.3) @ s.ravel()).reshape(9, 9)
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-12)
    # leader: E||e||^2 = tr(T S T^T) against LeaderTracking's recursion
    sc = _scenario("leader")
    cert = open_certificate(sc)
    net = sc.build_network()
    lt = LeaderTracking(net, sc.build_noise(), 0)
    x0 = rng.standard_normal((10, 1))
    z = net.spectrum().phi.T @ x0[:, 0]
    t = (np.eye(10)[1:] - np.eye(10)[:1]) @ net.spectrum().phi  # e = T delta_bar
    path = _exact(cert, sc, np.full((3, 10), 2.0), np.outer(z, z))
    ours = [np.trace(t @ p @ t.T) for p in path]
    theirs = lt.em_error(2.0, sc.dt, 3 * sc.substeps, x0)[:: sc.substeps]
    np.testing.assert_allclose(ours, theirs, rtol=1e-10)
    # the whitened Gram blocks are P^{-1/2} Phi*_k(P) P^{-1/2}
    k = rng.uniform(0.2, 1.0, (2, 10))
    r = np.linalg.cholesky(cert.p)
    for row, g in zip(k, cert.maps.gram(k)[:, 0], strict=True):
        f, hk = cert.maps.f(row), cert.maps.hk(row)
        adj = f.T @ cert.p @ f + sc.dt * sum(hc.T @ cert.p @ hc for hc in hk)
        np.testing.assert_allclose(r @ g @ r.T, adj, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("case", list(CASES))
def test_switched_exact_moments_decay_at_the_certified_rate(case):
    sc = _scenario(case)
    # A demanding rate (90 % of the anchors' certified rate) makes the bound tight.
    cert = open_certificate(sc, rate_fraction=0.9)
    assert 0 < cert.factor < 1 and cert.rate > 0
    pts = _extremes(cert, sc, 4, seed=1)
    rng = np.random.default_rng(2)
    steps = 30
    x = rng.standard_normal((cert.maps.dim, cert.maps.dim))
    starts = [_initial(cert, sc), x @ x.T]
    sequences = [
        [0, 1] * (steps // 2),  # bang-bang between the interval's ends
        list(rng.integers(0, len(pts), steps)),  # random switching among extreme points
    ]
    if len(pts) > 3:
        sequences.append([2, 3] * (steps // 2))  # bang-bang between per-agent extremes
    for s0 in starts:
        for seq in sequences:
            path = _exact(cert, sc, pts[seq], s0)
            v = np.einsum("tpq,pq->t", path, cert.p)
            bound = v[0] * cert.factor ** np.arange(steps + 1)
            assert np.all(v <= bound * (1 + 1e-9)), case
    # Not vacuous: twice Theorem 3.2's bound, outside C, breaks the bound.
    sig = sc.build_noise().bind(sc.build_network(), 1).sigma_bar
    n = sc.num_agents
    top = np.full((steps, n), 2 * n / ((n - 1) * sig**2))
    assert not cert.contains(top[:1])[0]
    v = np.einsum("tpq,pq->t", _exact(cert, sc, top, starts[0]), cert.p)
    assert np.any(v > v[0] * cert.factor ** np.arange(steps + 1))


class Sequence(Policy):
    """Plays the gain vectors ``gains[step]`` (open loop) in every episode."""

    name = "sequence"

    def __init__(self, sc, gains: np.ndarray, per_agent: bool) -> None:
        self.actions = action_from_gain(sc, gains if per_agent else gains[:, :1])

    def reset(self, num_envs: int) -> None:
        pass

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        return self.actions[np.asarray(ctx.step)].astype(np.float32)


@pytest.mark.parametrize("case", ["leader", "links_iid", "links_gains", "delay_gains"])
def test_monte_carlo_agrees_with_the_exact_switched_moment(case):
    sc = _scenario(case, horizon=1.0)
    cert = open_certificate(sc)
    pts = _extremes(cert, sc, 2, seed=3)
    seq = pts[np.random.default_rng(4).integers(0, len(pts), sc.max_steps)]
    per_agent = sc.action_mode == "gain"
    if not per_agent:
        seq = pts[np.arange(sc.max_steps) % 2]  # bang-bang between the common ends
    runs = rollout(Sequence(sc, seq, per_agent), sc, episodes=600, seed=0)
    d = (sc.num_agents - 1) * sc.state_dim
    path = _exact(cert, sc, seq, _initial(cert, sc))
    exact = np.array([np.trace(p[:d, :d]) for p in path])
    mc = runs.rel_disagreement
    se = mc.std(axis=0) / np.sqrt(mc.shape[0])
    assert np.all(np.abs(mc.mean(axis=0) - exact) <= 4 * se + 1e-9), case


@pytest.mark.parametrize("case", ["leader_gains", "links_gains", "delay_gains"])
def test_projection_lands_in_the_set_on_the_ray_to_the_centre(case):
    sc = _scenario(case)
    cert = open_certificate(sc)
    lo, hi = cert.gain_range
    k = np.random.default_rng(5).uniform(lo, hi, (24, cert.num_agents))
    inside = cert.contains(k)
    out = cert.project(k)
    assert cert.contains(out).all()
    np.testing.assert_array_equal(out[inside], k[inside])  # inside: untouched
    u, w = k - cert.centre, out - cert.centre
    u[:, ~cert.free] = w[:, ~cert.free] = 0
    t = (w * u).sum(axis=1) / np.maximum((u * u).sum(axis=1), 1e-300)
    np.testing.assert_allclose(w, t[:, None] * u, atol=1e-9)  # on the ray
    assert np.all((t >= 0) & (t <= 1)) and (~inside).any()
    # the far end of the step is outside: the projection goes as far as it can
    far = cert.centre + np.minimum(1.0, t + 1e-3)[:, None] * u
    assert not cert.contains(far[~inside]).any()
