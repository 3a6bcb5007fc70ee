# A 10–15 minute version of the study: Π-PILCO vs PILCO on the pendulum, one seed (seed 1 of the
# paper study's), the paper's PILCO settings with at most 10 episodes instead of 16 (so that a
# seed that does not solve the training context ends within them), fewer evaluation
# episodes per context (10 instead of 100).
systems: [pendulum]
algos:
  pilco: {variants: [natural, pi], seeds: [1]}
eval:
  n_episodes: 10
  seed: 12345
  steps: 200
  grids: [mass_length, length, mass]
overrides:
  pilco:
    pendulum:
      train: {max_episodes: 10}
