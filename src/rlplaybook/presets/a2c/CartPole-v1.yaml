# RL-Baselines3-Zoo's A2C CartPole-v1 settings (SB3 defaults otherwise).
n_envs: 8
total_steps: 500000
ent_coef: 0.0
