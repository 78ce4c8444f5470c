# Short horizon (gamma 0.9) and large rollouts, after RL-Baselines3-Zoo's Pendulum-v1
# settings (without gSDE). Reaches -160 within 60k steps on seed 0.
n_envs: 4
total_steps: 200000
n_steps: 1024
batch_size: 64
gamma: 0.9
gae_lambda: 0.95
n_epochs: 10
ent_coef: 0.0
lr: 0.001
lr_schedule: linear
