"""Noise models: binding to a network, formats, couplings and rejection."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.model.noise import (
    ChannelNoise,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    gaussian_fading,
    log_quantizer,
)


@pytest.fixture
def ring():
    return make_network("ring", num_agents=5)


def test_homogeneous_and_couplings(ring) -> None:
    ind = HomogeneousNoise(0.4).bind(ring, 2)
    assert ind.is_homogeneous and ind.is_linear
    assert ind.num_brownian == ring.num_channels
    np.testing.assert_array_equal(ind.brownian_index, np.arange(ring.num_channels))
    sym = HomogeneousNoise(0.4, coupling="symmetric").bind(ring, 2)
    assert sym.num_brownian == ring.num_links
    rev = ring.reverse_channels()
    np.testing.assert_array_equal(sym.brownian_index, sym.brownian_index[rev])
    mats = ind.linear_matrices()
    np.testing.assert_allclose(mats, 0.4 * np.broadcast_to(np.eye(2), mats.shape))
    rel = np.random.default_rng(0).standard_normal((3, ring.num_channels, 2))
    np.testing.assert_allclose(ind.apply(rel), 0.4 * rel)


def test_channel_noise_formats_agree(ring) -> None:
    e = ring.num_channels
    per_channel = np.linspace(0.1, 0.9, e)
    full = np.zeros((5, 5))
    full[ring.receivers, ring.senders] = per_channel
    as_dict = {
        (int(i), int(j)): float(s)
        for i, j, s in zip(ring.receivers, ring.senders, per_channel, strict=True)
    }
    for spec in (per_channel, full, as_dict):
        b = ChannelNoise(spec).bind(ring)
        np.testing.assert_allclose(b.sigma, per_channel)
        assert b.sigma_bar == pytest.approx(0.9)
        assert b.sigma_min == pytest.approx(0.1)
        assert not b.is_homogeneous


def test_matrix_noise_non_diagonal(ring) -> None:
    sig = np.array([[0.3, 0.2], [-0.1, 0.5]])
    b = MatrixNoise(sig).bind(ring, 2)
    rel = np.random.default_rng(1).standard_normal((4, ring.num_channels, 2))
    np.testing.assert_allclose(b.apply(rel), rel @ sig.T)
    assert b.sigma_bar == pytest.approx(np.linalg.norm(sig, 2))
    with pytest.raises(TypeError, match=r"Theorem 4\.2"):
        _ = b.sigma_min


def test_function_noise_checked(ring) -> None:
    def sat(rel: np.ndarray) -> np.ndarray:
        return 0.5 * rel / (1.0 + np.linalg.norm(rel, axis=-1, keepdims=True))

    b = FunctionNoise(sat, sigma_bar=0.5).bind(ring, 2)
    assert not b.is_linear
    with pytest.raises(TypeError, match="linear noise"):
        b.linear_matrices()
    with pytest.raises(ValueError, match="violates its declared bound"):
        FunctionNoise(lambda r: 2.0 * r, sigma_bar=1.0).bind(ring, 2)
    with pytest.raises(ValueError, match="shape of its input"):
        FunctionNoise(lambda r: r[..., :1], sigma_bar=1.0).bind(ring, 2)
    with pytest.raises(ValueError, match="NaN or inf"):
        FunctionNoise(lambda r: r * np.nan, sigma_bar=1.0).bind(ring, 2)
    with pytest.raises(TypeError, match="callable"):
        FunctionNoise(3.0, sigma_bar=1.0)  # type: ignore[arg-type]


def test_remark_models(ring) -> None:
    q = log_quantizer(0.6)
    assert q.sigma == pytest.approx(0.4 / 1.6)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        log_quantizer(1.0)
    net, noise = gaussian_fading(ring, mean=2.0, std=0.5)
    np.testing.assert_allclose(net.weights, 2.0)
    np.testing.assert_allclose(noise.bind(net).sigma, 0.25)


@pytest.mark.parametrize(
    ("factory", "message"),
    [
        (lambda: HomogeneousNoise(-0.1), ">= 0"),
        (lambda: HomogeneousNoise(float("nan")), "finite"),
        (lambda: HomogeneousNoise(0.1, coupling="shared"), "coupling"),
        (lambda: ChannelNoise([0.1, -0.2]), ">= 0"),
    ],
)
def test_bad_noise_rejected(factory, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        factory()


def test_bad_shapes_rejected(ring) -> None:
    with pytest.raises(ValueError, match="must have shape"):
        ChannelNoise(np.ones(3)).bind(ring)
    off_graph = np.zeros((5, 5))
    off_graph[0, 2] = 0.3  # 0 and 2 are not neighbours on the 5-ring
    with pytest.raises(ValueError, match="not channels"):
        ChannelNoise(off_graph).bind(ring)
    with pytest.raises(ValueError, match="not a channel"):
        ChannelNoise({(0, 2): 0.3}).bind(ring)
    with pytest.raises(ValueError, match="misses"):
        ChannelNoise({(0, 1): 0.3}).bind(ring)
    with pytest.raises(ValueError, match="must have shape"):
        MatrixNoise(np.eye(3)).bind(ring, 2)
    with pytest.raises(ValueError, match="finite"):
        MatrixNoise(np.full((2, 2), np.inf)).bind(ring, 2)


def test_noise_kinds_build_the_models_they_name(ring) -> None:
    from consensus_env.model.noise import NOISE_KINDS, NoiseSpec

    assert list(NOISE_KINDS) == ["homogeneous", "channel", "matrix", "log_quantizer"]
    net = lambda: ring  # noqa: E731
    hom = NoiseSpec("homogeneous", sigma=0.4, sigma_range=(0.2, 0.9)).model(net).bind(ring)
    np.testing.assert_array_equal(hom.sigma, np.full(ring.num_channels, 0.4))
    assert NoiseSpec("homogeneous", sigma=0.4, sigma_range=(0.2, 0.9)).sigma_bar == 0.9
    spec = NoiseSpec("channel", sigma=0.3, sigma_links=[[0, 1, 1.2]])
    ch = spec.model(net).bind(ring)
    # Agent 0 measures 1 and 1 measures 0 at 1.2; every other channel at 0.3.
    expected = np.where(
        ((ring.receivers == 0) & (ring.senders == 1))
        | ((ring.receivers == 1) & (ring.senders == 0)),
        1.2,
        0.3,
    )
    np.testing.assert_array_equal(ch.sigma, expected)
    assert spec.sigma_bar == 1.2
    sm = [[0.3, 0.4], [0.0, 0.0]]
    mat = NoiseSpec("matrix", sigma_matrix=sm).model(net).bind(ring, 2)
    np.testing.assert_array_equal(mat.matrices[3], np.array(sm))
    assert NoiseSpec("matrix", sigma_matrix=sm).sigma_bar == pytest.approx(0.5)
    q = NoiseSpec("log_quantizer", quantizer_rho=0.6)
    assert q.model(net).sigma == pytest.approx(0.25) == q.sigma_bar
    with pytest.raises(ValueError, match="entry \\(0, 2\\) is not a link"):
        NoiseSpec("channel", sigma_links=[[0, 2, 1.0]]).model(net)


def test_a_new_noise_kind_is_one_class_and_one_registration() -> None:
    from consensus_env.model.noise import (
        NOISE_KINDS,
        HomogeneousNoise,
        NoiseKind,
        register_noise_kind,
    )
    from consensus_env.scenario.spec import Scenario

    class Doubled(NoiseKind):
        name = "doubled"

        def model(self, spec, network):
            return HomogeneousNoise(2 * spec.sigma, spec.coupling)

        def sigma_bar(self, spec):
            return 2 * float(spec.sigma)

    with pytest.raises(ValueError, match="expected one of"):
        Scenario(noise="doubled")
    register_noise_kind(Doubled)
    try:
        sc = Scenario(noise="doubled", sigma=0.25)
        assert sc.sigma_bar == 0.5
        assert sc.build_noise().sigma == 0.5
        # The default gain range follows the kind's sigma_bar: 2 N / ((N-1) sigma_bar^2).
        assert sc.gain_range == (0.0, pytest.approx(2 * 10 / (9 * 0.25)))
        with pytest.raises(ValueError, match="already registered"):
            register_noise_kind(Doubled)
    finally:
        del NOISE_KINDS["doubled"]
    with pytest.raises(TypeError, match="NoiseKind subclass"):
        register_noise_kind(dict)
