# RL-Baselines3-Zoo's DQN settings for Atari (hyperparams/dqn.yml, `atari`) in our names,
# with the standard Atari stack of atari_wrappers=auto (docs/atari.md). SB3's DQN is
# vanilla (no double Q, no dueling) with max_grad_norm 10 and a Huber loss; it copies the
# target every 1000 env steps, which at train_freq 4 is every 250 gradient steps here.
# The replay holds uint8 frames: 100k transitions take 5.6 GB when full (docs/atari.md).
total_steps: 10000000
buffer_size: 100000
lr: 1.0e-4
batch_size: 32
learning_starts: 100000
target_update_interval: 250
train_freq: 4
gradient_steps: 1
exploration_fraction: 0.1
epsilon_start: 1.0
epsilon_end: 0.01
double_q: false
max_grad_norm: 10.0
gamma: 0.99
eval_every: 500000
eval_episodes: 10
