# The paper study (docs/benchmarks.md, "Protocol"): train at the nominal context, evaluate over
# context grids.
systems: [pendulum, cartpole]
algos:
  pilco: {variants: [natural, pi], seeds: [0, 1, 2, 3, 4]}
  sac: {variants: [natural, pi, dr], seeds: [0, 1, 2]}
  td3: {variants: [natural, pi], seeds: [0, 1, 2]}
  ppo: {variants: [natural, pi], seeds: [0, 1, 2]}
eval:
  n_episodes: 100
  seed: 12345
  steps: 200
  grids: [mass_length, length, mass]
overrides: {}
