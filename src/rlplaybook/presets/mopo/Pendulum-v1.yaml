# Pendulum-v1 datasets (docs/offline.md): 64x64 networks and Adam 1e-3 as our SAC and TD3+BC
# presets; a 64x64 model (as our MBPO preset), early-stopped at 50 epochs; h=5 and lambda=1
# (the paper's values for most tasks); rollouts refreshed every 500 gradient steps from 1,000
# dataset states (the paper's 50k starts are sized for 1M-transition datasets).
total_steps: 10000
hidden_sizes: [64, 64]
lr: 1.0e-3
batch_size: 128
model_hidden_sizes: [64, 64]
model_max_epochs: 50
rollout_length: 5
rollout_starts: 1000
model_refresh_every: 500
eval_every: 1000
