"""The torch back end of the integrator against the numpy one and the exact EM moments.

* same normals in, same states out (to rounding) for every gain form, noise
  model, coupling and layout, in numpy-in/numpy-out and tensor-in/tensor-out use;
* Monte Carlo with torch's own generators: z-tests of ``E||delta_k||^2`` and
  of the drift of the average against the exact Euler-Maruyama recursion;
* clear errors for bad back ends, devices, dtypes and mixed array kinds;
* ``import consensus_env`` does not import torch.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import consensus_env.sim.layouts as layouts
from consensus_env.exact.dense import em_second_moment
from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise, FunctionNoise, HomogeneousNoise, MatrixNoise
from consensus_env.sim.dynamics import ConsensusSDE, simulate

torch = pytest.importorskip("torch")


@pytest.fixture(params=["dense", "sparse"])
def layout(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setattr(layouts, "DENSE_AGENTS", 10**6 if request.param == "dense" else 0)
    return request.param


def _noises(net, n):
    rng = np.random.default_rng(1)
    sig = rng.uniform(0.1, 0.6, net.num_channels)
    return {
        "hom": HomogeneousNoise(0.3),
        "chan-sym": ChannelNoise(0.5 * (sig + sig[net.reverse_channels()]), "symmetric"),
        "mat": MatrixNoise(rng.uniform(-0.4, 0.4, (net.num_channels, n, n))),
        "mat-sym": MatrixNoise(rng.uniform(-0.4, 0.4, (net.num_channels, n, n)), "symmetric"),
    }


def _gains(rng, batch, n_agents, n):
    return [
        {"gain": 0.7},
        {"gain": rng.uniform(0.2, 1.0, batch)},
        {"gain": rng.uniform(0.2, 1.0, (batch, n_agents))},
        {"gain_matrix": rng.uniform(-0.3, 1.0, (n, n))},
        {"gain_matrix": rng.uniform(-0.3, 1.0, (batch, n, n))},
        {"gain_matrix": rng.uniform(-0.3, 1.0, (batch, n_agents, n, n))},
    ]


@pytest.mark.parametrize("noise_key", ["hom", "chan-sym", "mat", "mat-sym"])
def test_torch_matches_numpy_on_the_same_normals(noise_key, layout) -> None:
    net = make_network("ring", num_agents=4)
    n = 2
    noise = _noises(net, n)[noise_key]
    ref = ConsensusSDE(net, noise, n)
    tor = ConsensusSDE(net, noise, n, backend="torch", dtype=torch.float64)
    rng = np.random.default_rng(0)
    batch = 3
    x = rng.standard_normal((batch, 4, n))
    z = ref.draw_normals(rng, batch, 6)
    for kw in _gains(rng, batch, 4, n):
        for measure in (False, True):
            scale = rng.uniform(0.5, 2.0, batch) if measure else None
            drive = 0.1 * rng.standard_normal(x.shape)
            a = ref.integrate(x, 0.3, z, measure=measure, noise_scale=scale, drive=drive, **kw)
            # numpy in, numpy out (the loop runs in torch)
            b = tor.integrate(x, 0.3, z, measure=measure, noise_scale=scale, drive=drive, **kw)
            assert isinstance(b.state, np.ndarray) and isinstance(b.diverged, np.ndarray)
            np.testing.assert_allclose(b.state, a.state, rtol=1e-12, atol=1e-13)
            # tensors in, tensors out
            tkw = {
                k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v for k, v in kw.items()
            }
            xt = torch.as_tensor(x).clone()
            c = tor.integrate(
                xt,
                0.3,
                torch.as_tensor(z),
                measure=measure,
                noise_scale=None if scale is None else torch.as_tensor(scale),
                drive=torch.as_tensor(drive),
                **tkw,
            )
            assert isinstance(c.state, torch.Tensor) and c.state.dtype == torch.float64
            np.testing.assert_array_equal(xt.numpy(), x)  # input not modified
            np.testing.assert_allclose(c.state.numpy(), a.state, rtol=1e-12, atol=1e-13)
            if measure:
                np.testing.assert_allclose(b.measurements, a.measurements, rtol=1e-12, atol=1e-13)
                np.testing.assert_allclose(
                    c.measurements.numpy(), a.measurements, rtol=1e-12, atol=1e-13
                )


def test_function_noise_runs_on_torch_with_a_warning() -> None:
    net = make_network("ring", num_agents=5)
    lin = ConsensusSDE(net, HomogeneousNoise(0.4), 2)
    with pytest.warns(UserWarning, match="numpy callable"):
        fun = ConsensusSDE(net, FunctionNoise(lambda r: 0.4 * r, 0.4), 2, backend="torch")
    rng = np.random.default_rng(3)
    x = rng.standard_normal((4, 5, 2))
    z = lin.draw_normals(rng, 4, 7)
    a = lin.integrate(x, 0.5, z, gain=1.1, measure=True)
    b = fun.integrate(torch.as_tensor(x), 0.5, torch.as_tensor(z), gain=1.1, measure=True)
    np.testing.assert_allclose(b.state.numpy(), a.state, rtol=1e-12)


def test_float32_tensors_stay_float32_and_divergence_is_flagged() -> None:
    net = make_network("complete", num_agents=4)
    sde = ConsensusSDE(net, HomogeneousNoise(3.0), backend="torch", dtype=torch.float32)
    gens = sde.generators(0)
    x = torch.ones(2, 4, 1)
    x[:, 0] = -1.0
    res = sde.step(x, 50.0, 200, gens, gain=torch.tensor([50.0, 0.01]))
    assert res.state.dtype == torch.float32
    assert res.diverged.tolist() == [True, False]
    assert torch.isfinite(res.state).all()
    np.testing.assert_array_equal(res.state[0].numpy(), x[0].numpy())  # restored


def test_torch_streams_do_not_depend_on_interval_split_or_gain() -> None:
    net = make_network("ring", num_agents=6)
    sde = ConsensusSDE(net, HomogeneousNoise(0.3), backend="torch")
    one = sde.draw_normals(sde.generators(5, 2), 8, 12)
    parts = sde.generators(5, 2)
    two = torch.cat([sde.draw_normals(parts, 8, 5), sde.draw_normals(parts, 8, 7)])
    torch.testing.assert_close(one, two, rtol=0, atol=0)
    x = torch.zeros(8, 6, 1)
    a = sde.step(x + 1.0, 0.3, 12, sde.generators(5, 2), gain=0.0, measure=True)
    b = sde.integrate(x + 1.0, 0.3, one, gain=0.0, measure=True)
    torch.testing.assert_close(a.measurements, b.measurements, rtol=0, atol=0)
    # common random numbers: the next draw is the same whatever gain was used
    g1, g2 = sde.generators(9), sde.generators(9)
    sde.step(x + 1.0, 0.3, 12, g1, gain=0.1)
    sde.step(x + 1.0, 0.3, 12, g2, gain=2.0)
    torch.testing.assert_close(sde.draw_normals(g1, 8, 1), sde.draw_normals(g2, 8, 1))


@pytest.mark.parametrize(
    ("label", "net", "noise", "n"),
    [
        ("ring-hom", make_network("ring", num_agents=5), HomogeneousNoise(0.4), 1),
        ("star-chan-sym", make_network("star", num_agents=4), None, 1),
        ("path-mat", make_network("path", num_agents=3), "mat", 2),
    ],
    ids=["ring-hom", "star-chan-sym", "path-mat"],
)
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_torch_monte_carlo_matches_exact_em_moments(
    label, net, noise, n, dtype, layout, monte_carlo_z
) -> None:
    """z-tests against recursion (EM), with torch's own generators."""
    if noise is None:
        sig = np.random.default_rng(2).uniform(0.2, 0.6, net.num_channels)
        noise = ChannelNoise(0.5 * (sig + sig[net.reverse_channels()]), "symmetric")
    elif noise == "mat":
        noise = MatrixNoise(np.random.default_rng(4).uniform(-0.4, 0.4, (net.num_channels, n, n)))
    k, h, steps, paths = 0.8, 0.05, 40, 20000
    x0 = np.random.default_rng(5).standard_normal((net.num_agents, n))
    exact = em_second_moment(net, noise, k, state_dim=n, x0=x0, h=h, steps=steps)
    _, idx, z, drift, se = monte_carlo_z(
        net,
        noise,
        k,
        exact.msd,
        n=n,
        x0=x0,
        h=h,
        steps=steps,
        paths=paths,
        backend="torch",
        dtype=getattr(torch, dtype),
    )
    assert np.all(np.abs(z[1:]) < 4.5), z
    if np.all(exact.drift_ms[idx][1:] > 1e-12):
        zd = (drift.mean(axis=0)[1:] - exact.drift_ms[idx][1:]) / se[1:]
        assert np.all(np.abs(zd) < 4.5), zd
    else:  # symmetric scalar coupling conserves the average on every path
        assert np.abs(drift).max() < (1e-8 if dtype == "float32" else 1e-20)


def test_simulate_torch_is_reproducible_and_honours_per_path_gains() -> None:
    net = make_network("ring", num_agents=6)
    kw = dict(paths=64, horizon=0.5, dt=0.05, seed=3, backend="torch")
    a = simulate(net, HomogeneousNoise(0.3), 0.5, **kw)
    b = simulate(net, HomogeneousNoise(0.3), 0.5, **kw)
    np.testing.assert_array_equal(a.disagreement, b.disagreement)
    k = np.linspace(0.0, 1.0, 64)
    c = simulate(net, HomogeneousNoise(0.0), k, **kw)
    # zero gain, zero noise rows stay put; positive gains contract
    assert c.disagreement[0, -1] == pytest.approx(c.disagreement[0, 0])
    assert np.all(c.disagreement[1:, -1] < c.disagreement[1:, 0])


def test_bad_backend_device_dtype_and_mixing_rejected() -> None:
    net = make_network("ring", num_agents=4)
    noise = HomogeneousNoise(0.3)
    with pytest.raises(ValueError, match="backend must be one of"):
        ConsensusSDE(net, noise, backend="jax")
    with pytest.raises(ValueError, match="backend='numpy' runs on the CPU"):
        ConsensusSDE(net, noise, device="cuda")
    with pytest.raises(ValueError, match="device must name a torch device"):
        ConsensusSDE(net, noise, backend="torch", device="gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"cuda\.is_available"):
            ConsensusSDE(net, noise, backend="torch", device="cuda")
    with pytest.raises(ValueError, match=r"float32 or torch\.float64"):
        ConsensusSDE(net, noise, backend="torch", dtype=torch.float16)
    with pytest.raises(ValueError, match="float64 or float32"):
        ConsensusSDE(net, noise, dtype=np.float16)
    num = ConsensusSDE(net, noise)
    tor = ConsensusSDE(net, noise, backend="torch")
    x = np.zeros((2, 4, 1))
    z = num.draw_normals(np.random.default_rng(0), 2, 3)
    with pytest.raises(TypeError, match="backend='numpy'"):
        num.integrate(torch.zeros(2, 4, 1), 0.1, z, gain=1.0)
    with pytest.raises(TypeError, match="numpy array"):
        tor.integrate(torch.zeros(2, 4, 1, dtype=torch.float64), 0.1, z, gain=1.0)
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        tor.integrate(x, 0.1, z, gain=torch.ones(2))
    with pytest.raises(TypeError, match="torch generators draw tensors"):
        tor.step(x, 0.1, 3, tor.generators(0), gain=1.0)
    with pytest.raises(TypeError, match=r"numpy\.random\.Generator"):
        num.draw_normals(tor.generators(0), 2, 3)
    with pytest.raises(TypeError, match="mixes numpy and torch"):
        tor.draw_normals([np.random.default_rng(0), *tor.generators(0)], 2, 3)


def test_import_does_not_import_torch_or_numba() -> None:
    code = (
        "import sys, consensus_env, consensus_env.sim.dynamics, consensus_env.exact.sparse; "
        "print('torch' in sys.modules, 'numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False", out.stdout + out.stderr


def test_vector_and_shared_policy_envs_take_the_torch_backend() -> None:
    """Same seeds, same numpy streams: the torch integrator reproduces the numpy episodes."""
    from consensus_env.envs.shared_policy import SharedPolicyVecEnv
    from consensus_env.envs.vector import GainTuningVectorEnv

    runs = {}
    for be in ("numpy", "torch"):
        env = GainTuningVectorEnv(4, "ring10", backend=be)
        obs, _ = env.reset(seed=0)
        rewards = []
        for t in range(5):
            act = np.full((4, 1), 0.2 * t - 0.4, dtype=np.float32)
            obs, rew, _, _, _ = env.step(act)
            rewards.append(rew)
        runs[be] = (obs, np.array(rewards))
        assert env.engine.sde_of(0).backend == be
    np.testing.assert_allclose(runs["torch"][0], runs["numpy"][0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(runs["torch"][1], runs["numpy"][1], rtol=1e-10, atol=1e-10)
    shared = {}
    for be in ("numpy", "torch"):
        venv = SharedPolicyVecEnv("ring10", 2, seed=1, backend=be)
        venv.reset()
        out = venv.step(np.zeros((venv.num_envs, venv.action_space.shape[0]), np.float32))
        shared[be] = out[1]
    np.testing.assert_allclose(shared["torch"], shared["numpy"], rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ numba
@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_numba_kernel_matches_numpy_and_shares_its_streams(coupling) -> None:
    pytest.importorskip("numba")
    net = make_network("ring", num_agents=5)
    sig = np.random.default_rng(1).uniform(0.1, 0.6, net.num_channels)
    sig = 0.5 * (sig + sig[net.reverse_channels()])
    for noise, n in ((HomogeneousNoise(0.4, coupling), 1), (ChannelNoise(sig, coupling), 2)):
        ref = ConsensusSDE(net, noise, n)
        fast = ConsensusSDE(net, noise, n, backend="numba")
        rng = np.random.default_rng(0)
        batch = 3
        x = rng.standard_normal((batch, 5, n))
        for kw in (
            {"gain": 0.7},
            {"gain": rng.uniform(0.2, 1, batch)},
            {"gain": rng.uniform(0.2, 1, (batch, 5))},
        ):
            for measure in (False, True):
                extra = {}
                if measure:
                    extra = {
                        "noise_scale": rng.uniform(0.5, 2, batch),
                        "drive": 0.1 * rng.standard_normal(x.shape),
                    }
                r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
                a = ref.step(x, 0.3, 7, r1, measure=measure, **kw, **extra)
                b = fast.step(x, 0.3, 7, r2, measure=measure, **kw, **extra)
                # same normals drawn: the generators end in the same state
                assert r1.bit_generator.state == r2.bit_generator.state
                np.testing.assert_allclose(b.state, a.state, rtol=1e-12, atol=1e-13)
                if measure:
                    np.testing.assert_allclose(
                        b.measurements, a.measurements, rtol=1e-12, atol=1e-13
                    )
                np.testing.assert_array_equal(b.diverged, a.diverged)


def test_numba_flags_divergence_and_rejects_what_it_does_not_cover() -> None:
    pytest.importorskip("numba")
    net = make_network("complete", num_agents=4)
    fast = ConsensusSDE(net, HomogeneousNoise(3.0), backend="numba")
    x = np.ones((2, 4, 1))
    x[:, 0] = -1.0
    res = fast.step(
        x, 50.0, 200, np.random.default_rng(0), gain=np.array([50.0, 0.01]), measure=True
    )
    assert res.diverged.tolist() == [True, False]
    np.testing.assert_array_equal(res.state[0], x[0])
    assert np.all(res.measurements[0] == 0) and np.all(np.isfinite(res.state))
    # common random numbers: the draws do not depend on the gain
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    fast.step(x, 0.1, 5, r1, gain=0.1, measure=True)
    fast.step(x, 0.1, 5, r2, gain=np.array([5.0, 0.0]), measure=False)
    assert r1.bit_generator.state == r2.bit_generator.state
    with pytest.raises(ValueError, match="scalar gains"):
        fast.step(x, 0.1, 2, np.random.default_rng(0), gain_matrix=np.eye(1))
    with pytest.raises(ValueError, match="scalar intensities"):
        ConsensusSDE(net, MatrixNoise(np.zeros((net.num_channels, 1, 1))), backend="numba")
    with pytest.raises(TypeError, match="backend='numba'"):
        fast.integrate(torch.zeros(2, 4, 1), 0.1, torch.zeros(1, 2, net.num_channels), gain=1.0)


def test_gym_env_takes_the_numba_backend() -> None:
    pytest.importorskip("numba")
    from consensus_env.envs.gain_tuning import GainTuningEnv

    out = {}
    for be in ("numpy", "numba"):
        env = GainTuningEnv("ring10", backend=be)
        obs, _ = env.reset(seed=4)
        rews = [env.step(np.array([0.1 * t], np.float32))[1] for t in range(5)]
        out[be] = (obs, rews)
    np.testing.assert_allclose(out["numba"][1], out["numpy"][1], rtol=1e-10)


def test_interval_result_numpy_copies_tensors_to_the_host() -> None:
    net = make_network("ring", num_agents=4)
    sde = ConsensusSDE(net, HomogeneousNoise(0.2), backend="torch")
    res = sde.step(torch.ones(2, 4, 1), 0.1, 2, sde.generators(0), gain=1.0, measure=True)
    host = res.numpy()
    assert isinstance(host.state, np.ndarray) and isinstance(host.measurements, np.ndarray)
    np.testing.assert_array_equal(host.state, res.state.numpy())
    assert host.diverged.dtype == bool


def test_simulate_on_numba_reproduces_numpy_over_several_streams() -> None:
    pytest.importorskip("numba")
    net = make_network("ring", num_agents=6)
    kw = dict(paths=600, horizon=0.5, dt=0.05, seed=1, record_every=2)
    a = simulate(net, HomogeneousNoise(0.3), 0.8, **kw)
    b = simulate(net, HomogeneousNoise(0.3), 0.8, backend="numba", **kw)
    np.testing.assert_allclose(b.disagreement, a.disagreement, rtol=1e-10)


@pytest.mark.parametrize(
    ("net", "n", "weights"),
    [
        (make_network("ring", num_agents=10), 1, None),
        (make_network("ring", num_agents=10), 2, None),
        (make_network("random_regular", num_agents=40, degree=4, seed=2), 1, None),
        (make_network("ring", num_agents=6), 1, "random"),
    ],
)
def test_torch_generator_interval_equals_integrate_of_the_same_normals(net, n, weights) -> None:
    """step() with torch generators runs its own substep loop (normals drawn into one
    buffer, the drift and noise folded into one scatter): the same interval as
    integrate() of draw_normals' normals, to float64 rounding."""
    if weights == "random":
        w = np.random.default_rng(0).uniform(0.5, 2.0, net.num_agents)
        adj = net.adjacency() * np.sqrt(np.outer(w, w))
        net = type(net).from_adjacency(adj)
    sde = ConsensusSDE(net, HomogeneousNoise(0.4), n, backend="torch")
    x = torch.as_tensor(np.random.default_rng(1).standard_normal((16, net.num_agents, n)))
    for gain in (0.7, 0.0):
        a = sde.step(x, 0.2, 20, sde.generators(3), gain=gain)
        z = sde.draw_normals(sde.generators(3), 16, 20)
        b = sde.integrate(x, 0.2, z, gain=gain)
        torch.testing.assert_close(a.state, b.state, rtol=1e-12, atol=1e-12)
        if gain == 0.0:
            torch.testing.assert_close(a.state, x, rtol=0, atol=0)
