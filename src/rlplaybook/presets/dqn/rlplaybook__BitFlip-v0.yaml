# DQN + HER on 15 bits (Andrychowicz et al. 2017, section 4.1, bit flipping). With her=false the same
# 15k steps solve no evaluation episode (tests/algos/test_her.py).
env_kwargs: {n_bits: 15}
her: true
her_strategy: future
her_k: 4
total_steps: 15000
learning_starts: 1000
buffer_size: 100000
batch_size: 64
lr: 1.0e-3
gamma: 0.95
train_freq: 1
gradient_steps: 1
tau: 0.05
target_update_interval: 1
hidden_sizes: [64, 64]
exploration_fraction: 0.2
epsilon_start: 0.5
epsilon_end: 0.05
eval_every: 2500
eval_episodes: 20
