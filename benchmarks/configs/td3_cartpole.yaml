# TD3 on the contextual cart-pole swing-up: the TD3 paper's MuJoCo setting (net [400, 300],
# lr 1e-3, batch 256 as in SB3), 10k random steps = 50 episodes of exploration before
# learning, the same budget (150k) and gamma as SAC, and Ornstein-Uhlenbeck exploration noise
# 0.5 in [-1, 1]-rescaled action units as on the pendulum (td3_pendulum.yaml) instead of the
# TD3 paper's Gaussian 0.1. 51-56 min per run in the study (docs/benchmarks.md).
n_timesteps: 150000
policy: MlpPolicy
learning_rate: 1.0e-3
buffer_size: 150000
batch_size: 256
gamma: 0.99
learning_starts: 10000
noise_type: ornstein-uhlenbeck
noise_std: 0.5
train_freq: 1
gradient_steps: 1
policy_kwargs:
  net_arch: [400, 300]
