# Option-critic on Four Rooms (Bacon, Harb & Precup 2017): 4 options, the paper's tabular
# step sizes (the config defaults); docs/hierarchical.md has the transfer benchmark.
n_options: 4
total_steps: 200000
eval_every: 20000
eval_episodes: 20
