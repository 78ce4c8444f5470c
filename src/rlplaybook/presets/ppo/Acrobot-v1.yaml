# RL-Baselines3-Zoo's tuned PPO settings for Acrobot-v1.
n_envs: 16
total_steps: 1000000
n_steps: 256
gae_lambda: 0.94
gamma: 0.99
n_epochs: 4
ent_coef: 0.0
normalize_obs: true
