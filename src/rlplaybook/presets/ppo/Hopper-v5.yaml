# After RL-Baselines3-Zoo's Hopper settings (needs the mujoco extra). Not covered by a
# learning test on CPU.
n_envs: 1
total_steps: 1000000
normalize_obs: true
normalize_reward: true
n_steps: 512
batch_size: 32
gamma: 0.999
gae_lambda: 0.99
n_epochs: 5
lr: 9.80828e-05
ent_coef: 0.00229519
clip_eps: 0.2
max_grad_norm: 0.7
vf_coef: 0.835671
log_std_init: -2.0
activation: relu
hidden_sizes: [256, 256]
