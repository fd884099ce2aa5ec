# MAPPO (TorchRL; training/mappo.py) on the per-agent env, keyed by env id like the
# RL Zoo files.  Keys are MAPPOConfig fields; env_kwargs are the ParallelEnv's options.
consensus_env/NoisyConsensus-v0:
  env_kwargs:
    share_reciprocal: true
    link_stats: true
    agent_id: true
    degree_feature: true
  total_frames: 200000
  frames_per_batch: 2000
  num_epochs: 5
  minibatch_size: 500
  learning_rate: 0.0003
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coef: 0.0
  hidden: 64
  depth: 2
  obs_scale: 10.0
