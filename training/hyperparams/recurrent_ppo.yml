# sb3-contrib RecurrentPPO (an LSTM actor-critic; RL Zoo calls it ppo_lstm) in RL
# Zoo's format, keyed by env id.  The LSTM replaces frame stacking: the policy
# remembers past intervals.  No reward normalisation (see ppo.yml).
consensus_env/GainTuning-v0:
  n_envs: 64
  n_timesteps: !!float 3e5
  policy: 'MlpLstmPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 800
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64], lstm_hidden_size=32, activation_fn=nn.Tanh, log_std_init=-1.0)"
