# Pendulum-v1 datasets (docs/offline.md): the 64x64 networks of our SAC preset, 10k gradient
# steps (tests/offline/test_learning.py: 5k steps clone the expert data to within its return).
total_steps: 10000
hidden_sizes: [64, 64]
eval_every: 1000
