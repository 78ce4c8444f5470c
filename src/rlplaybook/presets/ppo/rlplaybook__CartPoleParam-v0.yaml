# RL-Baselines3-Zoo's tuned PPO settings for CartPole-v1 (presets/ppo/CartPole-v1.yaml), for
# our parameterizable CartPole (same dynamics at nominal parameters).
n_envs: 8
total_steps: 100000
n_steps: 32
batch_size: 256
gae_lambda: 0.8
gamma: 0.98
n_epochs: 20
ent_coef: 0.0
lr: 0.001
lr_schedule: linear
clip_eps: 0.2
clip_schedule: linear
