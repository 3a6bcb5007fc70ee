# PILCO / Π-PILCO on the contextual pendulum (MATLAB PILCO's setting: control every 0.1 s,
# 4 s horizon, one random episode). The evaluation runs 10 s: longer than the horizon.
# Three fresh policies per episode, screened for 20 L-BFGS iterations (the best goes on),
# leave local optima such as "swing up, hold to the end of the 4 s horizon, fall": they solved
# the training context on 10 of 10 tuning seeds of both variants within 16 episodes (median 4).
# What else was tried and what it gave: docs/notes.md.
env: pi_mdp/Pendulum-v0
model:
  horizon: 40
  action_repeat: 2
  n_random_episodes: 1
  policy_iterations: 100
  gp_iterations: 100
  policy_restarts: 3        # also optimise three fresh random policies per episode ...
  restart_screen_iterations: 20   # ... 20 iterations each; the best goes on, then the best wins
  policy_kwargs: {n_basis: 30}
train:
  max_episodes: 16          # 1 random + 15 learned = 64 s of interaction at most
  success_target: 0.9       # stop once strict success at the nominal context reaches this
  stop_seed: 999            # the stopping test's 100 start states, held out from the evaluation's
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
