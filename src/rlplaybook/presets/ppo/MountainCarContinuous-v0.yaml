# RL-Baselines3-Zoo's tuned PPO settings for MountainCarContinuous-v0, gSDE included
# (use_sde, PyTorch's default init as the zoo's ortho_init=False). docs/robustness.md has
# every seed's final; without gSDE the policy learns to stand still (0.0 on seeds 0-4).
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
use_sde: true
ortho_init: false
