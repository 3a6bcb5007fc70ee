# TD3 on the contextual pendulum: rl-zoo's Pendulum-v1 setting (net [400, 300], lr 1e-3,
# buffer 2e5) with SAC's budget of 50k steps, gamma 0.99, learning_starts 1000 and
# time-correlated exploration: Ornstein-Uhlenbeck noise 0.5 (SB3's defaults θ 0.15, dt 0.01).
# Our episodes start hanging and the reward exp(-4 (1 - cos θ)) is ~0 below horizontal, so
# the pole must be pumped up, which white noise does not do. noise_std is in SB3's [-1, 1]-
# rescaled action units (the same for the natural and the pi action box). 11-21 min per run
# in the study (docs/benchmarks.md). What else was tried and what it gave: docs/notes.md.
n_timesteps: 50000
policy: MlpPolicy
gamma: 0.99
buffer_size: 200000
learning_starts: 1000
noise_type: ornstein-uhlenbeck
noise_std: 0.5
gradient_steps: 1
train_freq: 1
learning_rate: 1.0e-3
policy_kwargs:
  net_arch: [400, 300]
