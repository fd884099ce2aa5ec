"""A saved stable-baselines3 model (and its VecNormalize statistics) as a policy.

:func:`load_rl_policy` reads the model, the statistics (a pickle, unpickled
only when trusted) and ``policy.json`` beside them, checks the model's spaces
against the scenario's env, and returns an :class:`~agents.base.SB3Policy`
that plays on the same common-random-number episodes as every other row.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

from agents.base import SB3Policy
from consensus_env.scenario.spec import Scenario
from training.env_factory import GAIN_TUNING_ID, is_multi_agent
from training.learners.sb3 import load_checkpoint_model
from training.learners.sb3_checkpoints import VECNORMALIZE, stats_file_for

__all__ = ["load_rl_policy", "vecnormalize_for"]


def vecnormalize_for(model_path: Path, fallback: Path | None = None) -> Path | None:
    """The VecNormalize statistics to play the model file ``model_path`` with.

    Its own (:func:`~training.learners.sb3_checkpoints.stats_file_for`: the
    statistics of the moment it was saved or selected) when they exist.  A
    selected model of a run written before those were kept
    (``best_model.zip`` without ``best_model_vecnormalize.pkl``) falls back to
    ``fallback`` (default: the ``vecnormalize.pkl`` beside it, the
    end-of-training statistics) with a warning naming both files; ``None``
    when neither exists (a run without normalisation).
    """
    own = stats_file_for(Path(model_path))
    if own.exists():
        return own
    other = Path(fallback) if fallback is not None else Path(model_path).with_name(VECNORMALIZE)
    if other == own or not other.exists():
        return other if fallback is not None else own
    warnings.warn(
        f"{own} is missing (a run written before selected models kept their own "
        f"normalisation statistics); playing {model_path} with {other}, the statistics "
        "at the end of training, which may differ from those it was selected with",
        stacklevel=2,
    )
    return other


def load_rl_policy(
    model_path: Path,
    vecnormalize_path: Path | None,
    sc: Scenario,
    *,
    name: str = "PPO",
    trust_pickles: bool = False,
) -> SB3Policy:
    """A trained model (and its VecNormalize statistics) as a policy.

    Model and statistics files are pickles: load only trusted files.  The
    statistics (a plain pickle) are unpickled only when the ``run.json`` of
    the run that wrote them lists their SHA-256, or ``trust_pickles``
    (``--trust-pickles``) is set (:func:`training.outputs.check_pickle_trusted`).
    """
    import pickle

    from training.learners.sb3_algorithms import is_recurrent

    meta_file = Path(model_path).parent / "policy.json"
    meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    algo = meta.get("algo", "ppo")
    # A central model of a per-agent scenario (GainTuning-v0, action_mode "gain")
    # plays on the central env; older runs without env_id are the scenario's default.
    multi = is_multi_agent(sc) and meta.get("env_id") != GAIN_TUNING_ID
    model = load_checkpoint_model(algo, Path(model_path))
    obs_rms, clip, eps = None, 10.0, 1e-8
    if vecnormalize_path is not None and Path(vecnormalize_path).exists():
        from training.outputs import check_pickle_trusted

        check_pickle_trusted(vecnormalize_path, trust=trust_pickles)
        try:
            with open(vecnormalize_path, "rb") as fh:
                vn = pickle.load(fh)
            obs_rms = vn.obs_rms if vn.norm_obs else None
            clip, eps = vn.clip_obs, vn.epsilon
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
            raise ValueError(
                f"normalisation statistics {vecnormalize_path} are corrupt or not a "
                f"VecNormalize file: {exc}"
            ) from None
    elif meta.get("normalize"):
        raise ValueError(
            f"model {model_path} was trained with normalised observations but its "
            f"statistics {vecnormalize_path} are missing; copy vecnormalize.pkl beside it"
        )
    frame_stack = meta.get("frame_stack", 1)
    options = dict(meta.get("env_kwargs") or {})
    _check_model_fits(model, sc, multi, int(frame_stack), Path(model_path), options)
    policy = SB3Policy(
        model,
        obs_rms=obs_rms,
        clip_obs=clip,
        epsilon=eps,
        multi_agent=multi,
        frame_stack=frame_stack,
        name=name,
        recurrent=is_recurrent(algo),
    )
    # The observation options it was trained with (NoisyConsensus-v0 env_kwargs).
    policy.observation_options = options
    return policy


def _check_model_fits(
    model: Any,
    sc: Scenario,
    multi: bool,
    stack: int,
    path: Path,
    options: dict[str, Any] | None = None,
) -> None:
    """Refuse a model whose spaces do not match the scenario's env (a clear error,
    not a broadcast error deep inside the rollout); ``options`` are the observation
    options it was trained with (``policy.json``'s ``env_kwargs``)."""
    if multi:
        from consensus_env.envs.parallel import NoisyConsensusParallelEnv

        env = NoisyConsensusParallelEnv(sc, **(options or {}))
        obs_space = env.observation_space(env.possible_agents[0])
        act_space = env.action_space(env.possible_agents[0])
    else:
        from consensus_env.envs.gain_tuning import GainTuningEnv

        env = GainTuningEnv(sc)
        obs_space, act_space = env.observation_space, env.action_space
    want_obs = (obs_space.shape[0] * stack, *obs_space.shape[1:])
    got_obs, got_act = model.observation_space.shape, model.action_space.shape
    if tuple(got_obs) != want_obs or tuple(got_act) != tuple(act_space.shape):
        raise ValueError(
            f"model {path} was trained for observations {tuple(got_obs)} and actions "
            f"{tuple(got_act)}; scenario {sc.name!r} gives {want_obs} and "
            f"{tuple(act_space.shape)} -- evaluate it on the scenario it was trained on"
        )
