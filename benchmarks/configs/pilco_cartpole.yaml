# PILCO / Π-PILCO on the contextual cart-pole swing-up: control every 0.1 s (action_repeat 2
# on the 0.05 s env), 4 s episodes (episode_steps 80), a 6 s prediction horizon (horizon 60
# model steps, longer than the episode, so that a policy that swings the pole through upright
# without catching it is penalised), 50 RBF basis functions. The pole angle θ is kept in the
# model state and augmented with (sin θ, cos θ) by exact trigonometric moment matching (MATLAB
# PILCO's gTrig) instead of modelling the (cos θ, sin θ) observations. As on the pendulum,
# three fresh policies per episode are screened for 20 L-BFGS iterations; the GP turns sparse
# past 100 points, on at most 300 inducing points (with 100, Π-PILCO tuning seeds 104 and 107
# stalled with the pole swinging through upright; with 300 they solved it in 8 and 11
# episodes). The evaluation runs 10 s. The moment matching runs on the compiled gp0 kernel
# (moments_backend cpp: 1.8x faster per evaluation than the torch path, equal to rounding; it
# needs ninja and a C++ compiler). What else was tried and what it gave: docs/notes.md.
env: pi_mdp/CartpoleSwingup-v0
model:
  horizon: 60
  action_repeat: 2
  episode_steps: 80
  n_random_episodes: 1
  policy_iterations: 150
  gp_iterations: 100
  policy_restarts: 3        # also optimise three fresh random policies per episode ...
  restart_screen_iterations: 20   # ... 20 iterations each; the best goes on, then the best wins
  sparse_threshold: 100     # above this many GP points ...
  num_inducing: 300         # ... a sparse GP on at most this many inducing points
  angle_observations: [[1, 2]]   # (cos θ, sin θ) at observation indices 1 and 2
  moments_backend: cpp      # gp0 in compiled C++ (pi_pilco/moments/gp0_kernel.cpp)
  policy_kwargs: {n_basis: 50}
train:
  max_episodes: 16          # 1 random + 15 learned = 64 s of interaction at most
  success_target: 0.9
  stop_seed: 999            # the stopping test's 100 start states, held out from the evaluation's
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
