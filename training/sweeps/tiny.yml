# Tiny default sweep: four cheap Monte Carlo runs plus one tiny train+evaluate run.
# Runs in well under a minute on two cores:
#     consensus-env sweep training/sweeps/tiny.yml --out results/sweeps/tiny
name: tiny
defaults:
  kind: montecarlo
  scenario: ring10
  montecarlo: {paths: 200, horizon: 5.0, dt: 0.01}
  train_eval: {total_timesteps: 512, n_envs: 4, evaluation: {episodes: 16}}
grid:
  sigma: [0.3, 0.5]
  gain: [k_star, small_gain]
runs:
  - kind: train_eval
