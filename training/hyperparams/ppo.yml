# PPO hyperparameters in RL Zoo's format (rl-baselines3-zoo/hyperparams/ppo.yml),
# keyed by Gymnasium env id: RL Zoo reads this file as it is
# (python -m rl_zoo3.train --conf-file training/hyperparams/ppo.yml ...).  Read
# here with yaml.safe_load; policy_kwargs strings are parsed, not evaluated
# (training/hyperparams.py).  The shared-policy PettingZoo env is not a Gymnasium
# env RL Zoo can build, so its settings are in shared_policy/ppo.yml.
consensus_env/GainTuning-v0:
  n_envs: 64
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  # No reward normalisation: VecNormalize clips normalised rewards at 10, which
  # cuts off exactly the rare heavy-tailed paths that dominate the mean-square
  # cost and biases PPO towards too-large gains.  The per-step reward is O(1).
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 800
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"
