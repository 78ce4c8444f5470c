# RL-Zoo's DQN Acrobot-v1 settings (rl-baselines3-zoo hyperparams/dqn.yml) in our names, with
# a 64x64 network instead of 256x256 (as for CartPole: cheaper per gradient step on a CPU).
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
hidden_sizes: [64, 64]
eval_every: 10000
