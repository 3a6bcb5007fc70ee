# SAC on the contextual pendulum: rl-zoo's tuned Pendulum-v1 setting (learning_rate 1e-3,
# everything else SB3's defaults: gamma 0.99, buffer 1e6, batch 256, learning_starts 100,
# net_arch [256, 256], ent_coef auto) but 50k steps instead of 20k. Our reward
# exp(-4 (1 - cos θ)) is ~0 until the pole is above horizontal and episodes start hanging down
# (Gymnasium: dense cost, uniform start), so exploration takes longer. Checked, seed 0, 20
# deterministic episodes: 20k steps -> 37.0 ± 1.0 (the policy spins the pole at full torque);
# 50k steps -> 155.8 ± 0.4 (swings up in ~2 s and holds), ~17 min on one shared core.
# Same config for the natural, pi and dr variants.
n_timesteps: 50000
policy: MlpPolicy
learning_rate: 1.0e-3
