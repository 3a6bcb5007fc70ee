# PILCO / Π-PILCO on the contextual cart-pole swing-up: control every 0.1 s, 2.5 s episodes
# (the original PILCO cart-pole's; a solved swing-up is upright after ~1.5 s), a 6 s
# prediction horizon (longer than the episode, so that a policy that swings the pole through
# upright without catching it, or catches it late, is penalised). The pole angle θ is kept
# in the model state and augmented with (sin θ, cos θ) by exact trigonometric moment matching (MATLAB
# PILCO's gTrig): with the raw (cos θ, sin θ) observations the GP is accurate but the
# policy converges to swinging through upright. Episode length: with 4 s episodes the first
# runs solved in 20-36 s of interaction (natural seeds 0-2: 28, 24, 36 s; Π seed 0: 20 s);
# with 2.5 s episodes natural seed 1 solved in 17.5 s (7 episodes) instead of 24 s: more
# policy updates per second of interaction. benchmarks/results/tuning/ has both.
env: pi_mdp/CartpoleSwingup-v0
model:
  horizon: 60
  action_repeat: 2
  episode_steps: 50
  n_random_episodes: 1
  policy_iterations: 150
  gp_iterations: 100
  policy_restarts: 1        # one fresh random policy per episode too (natural seed 0 needs it)
  angle_observations: [[1, 2]]   # (cos θ, sin θ) at observation indices 1 and 2
  policy_kwargs: {n_basis: 50}
train:
  max_episodes: 12          # 1 random + 11 learned = 30 s of interaction at most
  success_target: 0.9
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
