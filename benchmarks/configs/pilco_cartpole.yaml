# PILCO / Π-PILCO on the contextual cart-pole swing-up: control every 0.1 s, 4 s episodes,
# a 6 s prediction horizon (longer than the episode, so that a policy that swings the pole
# through upright without catching it is penalised). The pole angle θ is kept in the model
# state and augmented with (sin θ, cos θ) by exact trigonometric moment matching (MATLAB
# PILCO's gTrig): with the raw (cos θ, sin θ) observations the GP is accurate but the
# policy converges to swinging through upright. Settings chosen on seeds 0-2 (natural) and
# 0-1 (Π) in tuning runs. 2.5 s episodes (the original PILCO cart-pole's) were tried too:
# natural seed 1 solved in 17.5 s instead of 24 s, but natural seed 0 and Π seed 0 did not
# solve within 30 s (they did in 28 s and 20 s with 4 s episodes): the policy catches the
# pole but, never having held it past 2.5 s, lets it fall. benchmarks/results/tuning/.
env: pi_mdp/CartpoleSwingup-v0
model:
  horizon: 60
  action_repeat: 2
  episode_steps: 80
  n_random_episodes: 1
  policy_iterations: 150
  gp_iterations: 100
  policy_restarts: 1        # one fresh random policy per episode too (natural seed 0 needs it)
  angle_observations: [[1, 2]]   # (cos θ, sin θ) at observation indices 1 and 2
  policy_kwargs: {n_basis: 50}
train:
  max_episodes: 10          # 1 random + 9 learned = 40 s of interaction at most
  success_target: 0.9
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
