# PPO settings of the shared policy on the PettingZoo env NoisyConsensus-v0, in
# RL Zoo's key format but read only by `consensus-env train` (RL Zoo builds
# Gymnasium envs one observation per env; here every agent of every episode is
# one VecEnv row, SharedPolicyVecEnv).  n_timesteps and batch_size count rows
# (n_envs episodes x N agents; a rollout is n_steps x rows).
consensus_env/NoisyConsensus-v0:
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  # As above: no reward normalisation (its clipping hides the heavy tail).
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 1000
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"
