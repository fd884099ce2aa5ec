# Scenarios x seeds x noise levels: PPO-tuned gains against the paper's k*.
# Each run trains PPO for 20k steps and evaluates on 500 common-random-number
# episodes (about a minute per run on one core).
#     consensus-env sweep training/sweeps/noise_levels.yml --resume
name: noise_levels
defaults:
  kind: train_eval
  algo: ppo
  total_timesteps: 20000
  n_envs: 8
  num_cpus: 1
  evaluation: {episodes: 500, seed: 1000000, baselines: all}
grid:
  scenario: [ring10, speed_vs_error]
  sigma: [0.3, 0.5, 0.7]
  seed: [0, 1]
