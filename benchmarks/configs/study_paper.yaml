# The paper study (docs/benchmarks.md, "Protocol"): train at the nominal context, evaluate over
# context grids (length_fixed_radius: the cart-pole's length sweep with the pole's radius held
# at 0.045 m, a robustness check), Π cells also with the context estimated online (the
# cart-pole's on its 1-D sweeps only).
systems: [pendulum, cartpole]
algos:
  pilco: {variants: [natural, pi], seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  sac: {variants: [natural, pi, dr], seeds: [0, 1, 2]}
  td3: {variants: [natural, pi], seeds: [0, 1, 2]}
  ppo: {variants: [natural, pi], seeds: [0, 1, 2]}
eval:
  n_episodes: 100
  seed: 12345
  steps: 200
  grids: [mass_length, length, mass, length_fixed_radius]
  estimated_context:
    pendulum: [mass_length, length, mass]
    cartpole: [length, mass]
overrides: {}
