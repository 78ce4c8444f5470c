n_envs: 8
total_steps: 300000
episodes_per_update: 8
lr: 0.001
gamma: 0.99
