# TD3 on the contextual pendulum: rl-zoo's tuned Pendulum-v1 setting, with SAC's budget of 50k
# steps instead of 20k (SAC needed 50k on our hanging start and near-sparse reward, see
# sac_pendulum.yaml; TD3 was not re-checked). noise_std is in SB3's [-1, 1]-rescaled action
# units, so it means the same for the natural and the pi action box.
n_timesteps: 50000
policy: MlpPolicy
gamma: 0.98
buffer_size: 200000
learning_starts: 10000
noise_type: normal
noise_std: 0.1
gradient_steps: 1
train_freq: 1
learning_rate: 1.0e-3
policy_kwargs:
  net_arch: [400, 300]
