# SAC on the contextual cart-pole swing-up (dt 0.05 s, 200-step = 10 s episodes, reward
# exp(-2 d²/l²) of the tip distance: near zero until the pole is well above horizontal).
# SAC from states solves dm_control's (dense-reward) cartpole-swingup in <1e5 steps; on the
# pendulum our near-sparse reward needed 2.5x rl-zoo's budget, so 150k = 750 episodes.
# Time: ~57 steps/s on one shared core (2000-step timing run) -> ~45 min per seed and variant.
# gamma 0.99 (a 5 s horizon: a swing-up takes ~2-3 s), SB3's lr 3e-4 and batch 256,
# learning_starts 1000 (5 random episodes), the replay buffer holds the whole run.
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
