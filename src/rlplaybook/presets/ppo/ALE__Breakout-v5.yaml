# RL-Baselines3-Zoo's PPO settings for Atari (hyperparams/ppo.yml, `atari`) in our names.
# The standard Atari stack (no-op reset, frame skip 4 with max-pooling, 84x84 grey, 4 frames
# stacked, FIRE reset; life loss as episode end and reward clipping in training only) comes
# with atari_wrappers=auto; see docs/atari.md. SB3's CnnPolicy shares the Nature CNN
# between actor and critic: shared_network. The other values are SB3's PPO defaults.
n_envs: 8
total_steps: 10000000
n_steps: 128
n_epochs: 4
batch_size: 256
lr: 2.5e-4
lr_schedule: linear
clip_eps: 0.1
clip_schedule: linear
ent_coef: 0.01
vf_coef: 0.5
gamma: 0.99
gae_lambda: 0.95
max_grad_norm: 0.5
shared_network: true
eval_every: 500000
eval_episodes: 10
