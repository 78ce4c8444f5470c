# RL-Zoo's SAC Pendulum-v1 (20k steps, lr 1e-3, one gradient step per env step) with a
# smaller network and batch: on a CPU the 256x256 / batch-256 default costs ~5x the time
# per update and learns Pendulum no faster (docs/off_policy.md).
total_steps: 20000
lr: 1.0e-3
learning_starts: 100
batch_size: 128
hidden_sizes: [64, 64]
train_freq: 1
gradient_steps: 1
eval_every: 2000
