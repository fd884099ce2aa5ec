"""The re-exporting namespaces serve every name they list, from the defining module."""

from __future__ import annotations

import importlib

import pytest


@pytest.mark.parametrize("package", ["consensus_env", "consensus_env.envs", "agents", "training"])
def test_every_listed_name_resolves(package: str) -> None:
    pkg = importlib.import_module(package)
    for name in pkg.__all__:
        value = getattr(pkg, name)
        assert value is not None, name
        assert name in dir(pkg)
    with pytest.raises(AttributeError, match="no_such_name"):
        pkg.no_such_name  # noqa: B018


def test_a_lazy_name_is_the_defining_module_object() -> None:
    import consensus_env.envs as envs
    import training
    from consensus_env.envs.sb3 import ConsensusVecEnv
    from training.learners.sb3 import train

    assert envs.ConsensusVecEnv is ConsensusVecEnv
    assert training.train is train


def test_figure_tail_writes_the_file(tmp_path) -> None:
    from matplotlib.figure import Figure

    from consensus_env.plotting import label_axes, save_figure

    fig = Figure()
    ax = fig.subplots()
    ax.plot([0, 1], [1, 0], label="line")
    label_axes(ax, "x", "y", "title")
    path = save_figure(fig, tmp_path / "f.png", dpi=50)
    assert path.is_file() and path.stat().st_size > 0
    assert ax.get_xlabel() == "x" and ax.get_title() == "title"
    assert ax.get_legend() is not None
