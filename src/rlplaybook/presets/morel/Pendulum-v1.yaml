# Pendulum-v1 datasets (docs/offline.md): MOPO's preset (64x64 networks, Adam 1e-3, a 64x64
# model fitted once, h=5 rollouts from 1,000 dataset states every 500 gradient steps) in the
# pessimistic MDP instead of the penalised one. HALT above a disagreement of 0.05 (max pairwise
# distance of the members' mean s' - s, env units): about the 99th percentile of it on the
# dataset's own (s, a) (tests' mixed dataset: median 0.013, 99% 0.053, max 0.075), so data-like
# steps go on (0.02, below the median, halted half of all rollouts and the policy learned
# nothing: -995 on seed 0); kappa 100 is above any return an h=5 rollout can collect (>= -82).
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
halt_threshold: 0.05
