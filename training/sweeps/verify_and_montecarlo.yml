# The verification suite next to a Monte Carlo scan of the gain around k*
# (gains 0.5 k* ... 2 k* of ring10 at sigma = 0.5, where k* = 2.22).
name: verify_and_montecarlo
runs:
  - {kind: verify, quick: true, seed: 0, num_cpus: 2}
  - {kind: montecarlo, scenario: ring10, gain: 1.11, paths: 2000}
  - {kind: montecarlo, scenario: ring10, gain: k_star, paths: 2000}
  - {kind: montecarlo, scenario: ring10, gain: 3.33, paths: 2000}
  - {kind: montecarlo, scenario: ring10, gain: 4.44, paths: 2000}
