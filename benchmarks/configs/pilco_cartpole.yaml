# PILCO / Π-PILCO on the contextual cart-pole swing-up: control every 0.1 s (action_repeat 2
# on the 0.05 s env), 4 s episodes (episode_steps 80), a 6 s prediction horizon (horizon 60
# model steps, longer than the episode, so that a policy that swings the pole through upright
# without catching it is penalised), 50 RBF basis functions. The pole angle θ is kept in the
# model state and augmented with (sin θ, cos θ) by exact trigonometric moment matching (MATLAB
# PILCO's gTrig) instead of modelling the (cos θ, sin θ) observations. The evaluation runs
# 10 s. What else was tried and what it gave: docs/notes.md.
env: pi_mdp/CartpoleSwingup-v0
model:
  horizon: 60
  action_repeat: 2
  episode_steps: 80
  n_random_episodes: 1
  policy_iterations: 150
  gp_iterations: 100
  policy_restarts: 1        # also optimise one fresh random policy per episode, keep the better
  angle_observations: [[1, 2]]   # (cos θ, sin θ) at observation indices 1 and 2
  policy_kwargs: {n_basis: 50}
train:
  max_episodes: 10          # 1 random + 9 learned = 40 s of interaction at most
  success_target: 0.9
  stop_seed: 999            # the stopping test's 100 start states, held out from the evaluation's
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
