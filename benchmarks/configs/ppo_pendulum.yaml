# PPO on the contextual pendulum: rl-zoo's tuned Pendulum-v1 setting (4 envs x 1024 steps per
# rollout, gSDE) except gamma 0.98 instead of 0.9. Our reward is exp(-4 (1 - cos θ)) from a
# hanging start: ~0 until the pole is above horizontal, so the 10-step (0.5 s) horizon of
# gamma 0.9 cannot see a 2-3 s swing-up (rl-zoo's dense cost guides it step by step).
# The check behind gamma 0.98: docs/notes.md.
n_envs: 4
n_timesteps: 100000
policy: MlpPolicy
n_steps: 1024
gae_lambda: 0.95
gamma: 0.98
n_epochs: 10
ent_coef: 0.0
learning_rate: 1.0e-3
clip_range: 0.2
use_sde: true
sde_sample_freq: 4
