# RL-Zoo's DQN CartPole-v1 settings (rl-baselines3-zoo hyperparams/dqn.yml) in our names,
# with a 64x64 network instead of 256x256: as sample-efficient here and ~3x cheaper per
# gradient step on a CPU (docs/off_policy.md). SB3 copies the target every 10 env steps,
# i.e. once after each round of 128 gradient steps: target_update_interval 128.
total_steps: 50000
lr: 2.3e-3
batch_size: 64
buffer_size: 100000
learning_starts: 1000
gamma: 0.99
# Robust on every seed (issue 19): with 1-step targets, a hard copy every 128 gradient
# steps and a constant lr, seeds 0 and 2 ended at 59 and 36 (seed 0 never learned; its
# evaluations swung 23-148). 5-step returns carry the sparse signal of long episodes back
# faster, a linear lr decay to 0 stops late oscillation, and a target copy every 256
# gradient steps (two training rounds) keeps the bootstrap target still while it learns:
# seeds 0-7 all end at 500 at the final evaluation (docs/off_policy.md).
n_step: 5
lr_schedule: linear
target_update_interval: 256
train_freq: 256
gradient_steps: 128
exploration_fraction: 0.16
epsilon_start: 1.0
epsilon_end: 0.04
hidden_sizes: [64, 64]
eval_every: 5000
