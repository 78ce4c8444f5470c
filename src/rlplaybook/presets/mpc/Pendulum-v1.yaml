# PETS-style MPC sized for one CPU core: the seed's H=15 and L=3 with N=100 / M=10 (not
# N=512 / M=64: on this CPU that is ~150 ms per real step instead of ~60, docs/model_based.md)
# and 64x64 ensemble members. Learned reward; reaches -300 within ~1k real steps.
total_steps: 3000
population: 100
elites: 10
horizon: 15
iterations: 3
model_hidden_sizes: [64, 64]
random_steps: 200
eval_every: 600
eval_episodes: 5
