# A few-minute version of the study: Π-PILCO vs PILCO on the pendulum, one seed, fewer
# evaluation episodes and a shorter policy optimisation.
systems: [pendulum]
algos:
  pilco: {variants: [natural, pi], seeds: [0]}
eval:
  n_episodes: 10
  seed: 12345
  steps: 200
  grids: [mass_length, length, mass]
overrides:
  pilco:
    pendulum:
      model: {policy_iterations: 40, gp_iterations: 50}
      train: {max_episodes: 6}
