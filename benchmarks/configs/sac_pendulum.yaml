# SAC on the contextual pendulum: rl-zoo's tuned Pendulum-v1 setting (learning_rate 1e-3,
# everything else SB3's defaults: gamma 0.99, buffer 1e6, batch 256, learning_starts 100,
# net_arch [256, 256], ent_coef auto) but 50k steps instead of 20k: our reward
# exp(-4 (1 - cos θ)) is ~0 until the pole is above horizontal and episodes start hanging down
# (Gymnasium: dense cost, uniform start), so exploration takes longer. Same config for the
# natural, pi and dr variants. The check behind 50k steps: docs/notes.md.
n_timesteps: 50000
policy: MlpPolicy
learning_rate: 1.0e-3
