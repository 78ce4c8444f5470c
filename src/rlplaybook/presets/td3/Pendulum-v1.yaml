# RL-Zoo's TD3 Pendulum-v1 (gamma 0.98, Gaussian noise 0.1, lr 1e-3, one gradient step per
# env step) with a smaller network, batch and warm-up, as for SAC (docs/off_policy.md).
total_steps: 20000
gamma: 0.98
lr: 1.0e-3
buffer_size: 200000
learning_starts: 1000
batch_size: 128
hidden_sizes: [64, 64]
action_noise: 0.1
train_freq: 1
gradient_steps: 1
eval_every: 2000
