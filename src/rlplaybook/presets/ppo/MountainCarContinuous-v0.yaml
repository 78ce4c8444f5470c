# After RL-Baselines3-Zoo's MountainCarContinuous-v0 settings (gSDE replaced by a small
# fixed initial std). Does NOT reach the flag: seeds 0-4 end at 0.0 after 20k steps (the
# policy learns to stand still; docs/robustness.md), where RL-Zoo's 88.3 relies on gSDE's
# state-dependent exploration, which we do not have yet.
n_envs: 1
total_steps: 20000
normalize_obs: true
normalize_reward: true
n_steps: 8
batch_size: 256
gae_lambda: 0.9
gamma: 0.9999
n_epochs: 10
ent_coef: 0.00429
lr: 7.77e-05
clip_eps: 0.1
max_grad_norm: 5.0
vf_coef: 0.19
log_std_init: -3.29
