# MAPPO with the graph actor (training/learners/gnn.py: one round of mean-aggregation message
# passing over the communication graph); otherwise the settings of mappo.yml.
consensus_env/NoisyConsensus-v0:
  actor: gnn
  gnn_rounds: 1
  env_kwargs:
    share_reciprocal: true
    link_stats: true
    agent_id: true
    degree_feature: true
    state_mode: privileged
  total_frames: 200000
  num_envs: 40
  frames_per_batch: 2000
  num_epochs: 5
  minibatch_size: 500
  learning_rate: 0.0003
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coef: 0.0
  normalize_advantage: true
  hidden: 64
  depth: 2
  obs_norm: true
  init_scale: 0.1
  reward_clip: 2.0
  critic_input: state
  eval_every: 20000
  eval_episodes: 128
