"""``consensus-env compare``: the paper's k* against learned gains, fairly.

On a scenario it (1) computes the analytic and exact-optimal baselines, (2)
trains a learner within a wall-time budget, (3) evaluates everything on the same
common-random-number episodes (seeds far from the training seeds) and (4)
writes a results folder.  Modules: ``roster`` (the scenario, its baselines,
the learner's env, saved models as policies), ``run`` (the job), ``summary``
(paired verdicts) and ``plots``; the learners come from
:mod:`training.learners.registry`.

Scenarios (presets, also named by the letters a-d):

``a`` / ``ring10``
    Homogeneous ring, the paper's setting.  Baselines: k*, the small-gain
    choice, the exact-optimal constant gain and open-loop schedule.
``b`` / ``hetero_ring10``
    Heterogeneous ``sigma_ji``; per-agent gains, learned by default by one
    central PPO policy that outputs all ``N`` gains (``GainTuning-v0``, the
    scenario's ``action_mode="gain"``) with settings scaled from ``N`` and
    the horizon (:mod:`training.scaled_hyperparams`); the decentralised
    learners are options: shared-parameter PPO through the ParallelEnv
    (``env="consensus_env/NoisyConsensus-v0"``) and MAPPO (``algo="mappo"``).
    Baselines: k* at ``sigma_bar``, the exact-optimal
    common gain and the exact-optimal per-agent gains.
``c`` / ``unknown_sigma``
    ``sigma`` redrawn each episode from a range and never observed; ``log``
    reward.  Baselines: k* at the nominal ``sigma`` and the oracle k* at the
    true ``sigma``.
``d`` / ``speed_vs_error``
    Disagreement weighed against the drift of the network average.
    Baselines: k*, the exact-optimal constant and open-loop schedule.
"""
