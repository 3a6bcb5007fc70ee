# PILCO / Π-PILCO on the contextual cart-pole swing-up: control every 0.1 s, 4 s horizon.
env: pi_mdp/CartpoleSwingup-v0
model:
  horizon: 40
  action_repeat: 2
  n_random_episodes: 1
  policy_iterations: 100
  gp_iterations: 100
  policy_kwargs: {n_basis: 30}
train:
  max_episodes: 5           # 5 x 4 s = 20 s of interaction at most
  success_target: 0.9
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
