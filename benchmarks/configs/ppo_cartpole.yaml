# PPO on the contextual cart-pole swing-up: on-policy, so 10x the off-policy budget (1M steps).
# 4 envs x 1024 steps per rollout, gamma 0.99 (a 5 s horizon), gSDE exploration (SB3's
# default initial log-std 0) as in rl-zoo's pendulum setting, SB3's lr 3e-4 and a [256, 256]
# net as for SAC. 6-7 min per run in the study (docs/benchmarks.md).
n_envs: 4
n_timesteps: 1000000
policy: MlpPolicy
n_steps: 1024
batch_size: 256
gae_lambda: 0.95
gamma: 0.99
n_epochs: 10
ent_coef: 0.0
learning_rate: 3.0e-4
clip_range: 0.2
use_sde: true
sde_sample_freq: 4
policy_kwargs:
  net_arch: [256, 256]
