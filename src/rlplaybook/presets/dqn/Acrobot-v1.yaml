# RL-Zoo's DQN Acrobot-v1 settings (rl-baselines3-zoo hyperparams/dqn.yml) in our names, its
# 256x256 network included: a 64x64 one (2.5x cheaper per gradient step here) ended below
# RL-Zoo's -76.6 on all of seeds 0-4 (median -93.1), 256x256 on 3 of 5 (median -75.1;
# docs/robustness.md).
# SB3's gradient_steps -1 is one gradient step per env step: 4 per round of 4 env steps, so
# its target copy every 250 env steps is every 250 of our gradient steps.
total_steps: 100000
lr: 6.3e-4
batch_size: 128
buffer_size: 50000
learning_starts: 0
gamma: 0.99
target_update_interval: 250
train_freq: 4
gradient_steps: 4
exploration_fraction: 0.12
epsilon_start: 1.0
epsilon_end: 0.1
hidden_sizes: [256, 256]
eval_every: 10000
