# Pendulum-v1 datasets (docs/offline.md): 64x64 networks as our SAC preset; the paper's rates.
# CQL needs far more gradient steps than BC, TD3+BC or IQL here (docs/offline.md).
total_steps: 50000
hidden_sizes: [64, 64]
eval_every: 5000
