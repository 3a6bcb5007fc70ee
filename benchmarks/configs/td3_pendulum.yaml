# TD3 on the contextual pendulum: rl-zoo's Pendulum-v1 setting (net [400, 300], lr 1e-3,
# buffer 2e5) with SAC's budget of 50k steps and time-correlated exploration. rl-zoo's
# Gaussian noise 0.1 (and 10k random steps, gamma 0.98) never saw a reward here in 50k
# steps: our episodes start hanging and the reward exp(-4 (1 - cos θ)) is ~0 below
# horizontal, so the pole must be pumped up, which white noise does not do (Gymnasium's
# Pendulum starts anywhere on the circle with a dense cost). Gaussian 0.5 with gamma 0.99
# still had no reward after 26k steps. Ornstein-Uhlenbeck noise 0.5 (SB3's defaults θ 0.15,
# dt 0.01), gamma 0.99, learning_starts 1000: the first swing-ups after ~45k steps; seed 0,
# deterministic, 100 episodes at the nominal context: mean return 134 (SAC 154), but the pole
# comes to rest within the strict criterion in only 4 % of them (the policy chatters around
# upright). noise_std is in SB3's [-1, 1]-rescaled action units (the same for the natural and
# the pi action box). ~12 min per run on one core.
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
