# Pendulum-v1 datasets (docs/offline.md): 64x64 networks as our SAC preset, Adam 1e-3 (the
# paper's 3e-4 is paced for 1M steps; tests/offline/test_learning.py measures 6k steps at 1e-3).
total_steps: 10000
hidden_sizes: [64, 64]
lr: 1.0e-3
eval_every: 1000
