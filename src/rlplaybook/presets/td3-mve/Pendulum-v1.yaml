# Our TD3 preset for Pendulum-v1 (presets/td3) with its critic targets expanded H=3 steps
# through a small ensemble refit every 250 env steps (the seed's 250-1000); the
# model's size is MBPO's preset's (docs/model_based.md).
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
model_hidden_sizes: [64, 64]
model_refresh_every: 250
mve_horizon: 3
