# After RL-Baselines3-Zoo's HalfCheetah settings (needs the mujoco extra). Not covered by a
# learning test on CPU.
n_envs: 1
total_steps: 1000000
normalize_obs: true
normalize_reward: true
n_steps: 512
batch_size: 64
gamma: 0.98
gae_lambda: 0.92
n_epochs: 20
lr: 2.0633e-05
ent_coef: 0.000401762
clip_eps: 0.1
max_grad_norm: 0.8
vf_coef: 0.58096
log_std_init: -2.0
activation: relu
hidden_sizes: [256, 256]
