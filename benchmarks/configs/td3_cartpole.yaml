# TD3 on the contextual cart-pole swing-up: the TD3 paper's MuJoCo setting (net [400, 300],
# lr 1e-3, batch 256 as in SB3, 10k random steps = 50 episodes of exploration before learning,
# same budget (150k) and gamma as SAC, but Ornstein-Uhlenbeck exploration noise 0.5 in
# [-1, 1]-rescaled action units instead of the TD3 paper's Gaussian 0.1: on the pendulum, whose
# episodes also start hanging under a near-sparse reward, Gaussian noise never found a reward
# in 50k steps and OU 0.5 did (td3_pendulum.yaml); not yet checked on the cart-pole.
# Time: ~54 steps/s once learning (2000-step timing run) -> ~45 min per seed and variant.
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
