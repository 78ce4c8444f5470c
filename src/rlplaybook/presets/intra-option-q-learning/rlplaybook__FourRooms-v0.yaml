# Four Rooms with the hallway options beside the primitive actions (Sutton, Precup & Singh
# 1999); docs/hierarchical.md has the measured episodes-to-near-optimal per seed.
option_set: hallways+primitives
total_steps: 50000
eval_every: 10000
eval_episodes: 20
