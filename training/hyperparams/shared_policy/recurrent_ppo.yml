# sb3-contrib RecurrentPPO for the shared policy on NoisyConsensus-v0 (read only by
# `consensus-env train`; rows are agents, see ppo.yml beside this file).  Every row
# keeps its own LSTM state.  env_kwargs: the ParallelEnv's observation options.
consensus_env/NoisyConsensus-v0:
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpLstmPolicy'
  env_kwargs: "dict(share_reciprocal=True, link_stats=True, agent_id=True, degree_feature=True)"
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 1000
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64], lstm_hidden_size=32, activation_fn=nn.Tanh, log_std_init=-1.5)"
