# Deep option-critic on CartPole (docs/hierarchical.md): the config's A2OC-style defaults
# (8 options, 5-step returns, RMSprop, xi 0.01) with lr 2e-3 instead of 7e-4. At 7e-4 the
# final greedy returns after 100k steps were 126-164 on seeds 0-2; at 2e-3 seeds 0-2 and
# 10-12 all end at 500 after 75k steps (and 103-218 after 50k).
n_envs: 8
total_steps: 75000
lr: 0.002
eval_every: 5000
