# Pendulum-v1 datasets (docs/offline.md): 64x64 networks as our SAC preset, Adam 1e-3 (at the
# paper's 3e-4, 3k steps leave the critics too rough for the advantage weights: docs/offline.md).
total_steps: 10000
hidden_sizes: [64, 64]
lr: 1.0e-3
eval_every: 1000
