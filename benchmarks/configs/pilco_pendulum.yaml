# PILCO / Π-PILCO on the contextual pendulum (MATLAB PILCO's setting: control every 0.1 s,
# 4 s horizon, one random episode). The evaluation runs 10 s: longer than the horizon.
# policy_restarts leaves local optima such as "swing up, hold to the end of the 4 s horizon,
# fall". What else was tried and what it gave: docs/notes.md.
env: pi_mdp/Pendulum-v0
model:
  horizon: 40
  action_repeat: 2
  n_random_episodes: 1
  policy_iterations: 100
  gp_iterations: 100
  policy_restarts: 1        # also optimise one fresh random policy per episode, keep the better
  policy_kwargs: {n_basis: 30}
train:
  max_episodes: 10          # 1 random + 9 learned = 40 s of interaction
  success_target: 0.9       # stop once strict success at the nominal context reaches this
eval:
  n_episodes: 100
  steps: 200
  seed: 12345
