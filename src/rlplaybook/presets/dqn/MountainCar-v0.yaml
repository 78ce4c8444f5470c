# RL-Zoo's DQN MountainCar-v0 settings (rl-baselines3-zoo hyperparams/dqn.yml) in our names.
# SB3 copies the target every 600 env steps; with 8 gradient steps per 16 env steps that is
# every 300 of our gradient steps. Our DQN is Double DQN by default (SB3's is not).
total_steps: 120000
lr: 4.0e-3
batch_size: 128
buffer_size: 10000
learning_starts: 1000
gamma: 0.98
target_update_interval: 300
train_freq: 16
gradient_steps: 8
exploration_fraction: 0.2
epsilon_start: 1.0
epsilon_end: 0.07
hidden_sizes: [256, 256]
eval_every: 12000
