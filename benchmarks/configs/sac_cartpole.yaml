# SAC on the contextual cart-pole swing-up (dt 0.05 s, 200-step = 10 s episodes, reward
# exp(-2 d²/l²) of the tip distance: near zero until the pole is well above horizontal).
# 150k steps = 750 episodes, gamma 0.99 (a 5 s horizon: a swing-up takes ~2-3 s), SB3's
# lr 3e-4 and batch 256, learning_starts 1000 (5 random episodes); the replay buffer holds
# the whole run. 51-56 min per run in the study (docs/benchmarks.md, "What a study costs").
n_timesteps: 150000
policy: MlpPolicy
learning_rate: 3.0e-4
buffer_size: 150000
batch_size: 256
gamma: 0.99
tau: 0.005
learning_starts: 1000
train_freq: 1
gradient_steps: 1
ent_coef: auto
policy_kwargs:
  net_arch: [256, 256]
