# Our SAC preset for Pendulum-v1 (RL-Zoo lr 1e-3, 64x64 nets, batch 128) plus MBPO's short
# model rollouts: K=1, 5 imagined per real transition, 10 SAC gradient steps per env step.
# The model is refit (and the imagined data refreshed) every 100 env steps from step 100,
# below the seed's 250-1000: on a task solved in ~1k steps the early refits are what pay
# (seed 0: -200 at 1,000 real steps; at 250 / 200 it took 1,500; docs/model_based.md).
total_steps: 5000
lr: 1.0e-3
learning_starts: 100
batch_size: 128
hidden_sizes: [64, 64]
gradient_steps: 10
model_hidden_sizes: [64, 64]
rollout_length: 1
imagined_ratio: 5.0
model_refresh_every: 100
eval_every: 500
