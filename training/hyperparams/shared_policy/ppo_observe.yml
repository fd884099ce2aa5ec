# PPO on NoisyConsensus-v0 with the optional observation entries (RL Zoo format;
# env_kwargs are the ParallelEnv's observation options, also recorded in the
# run's policy.json so that evaluation rebuilds the same observation).
# share_reciprocal: one message per link and interval from each neighbour;
# link_stats: running per-link log noise-to-signal ratios; agent_id/degree_feature:
# who the agent is.  Same PPO settings as ppo.yml otherwise.
consensus_env/NoisyConsensus-v0:
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  env_kwargs: "dict(share_reciprocal=True, link_stats=True, agent_id=True, degree_feature=True)"
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 1000
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.5)"
