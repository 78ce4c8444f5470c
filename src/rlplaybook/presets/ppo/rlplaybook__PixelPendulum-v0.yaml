# PPO from 64x64 grey frames through the shared Nature CNN: 3 stacked frames, the state
# preset's short horizon (gamma 0.9) and no entropy bonus, 8 envs x 512 steps, 4 epochs of
# 256 (10 epochs of 64, the state preset's, cost ~6x the CNN updates per rollout on a CPU).
# Seeds 0-2 cross -400 at 100k-120k env steps and end at -156 / -188 / -161 (docs/dreamer.md).
n_envs: 8
total_steps: 200000
frame_stack: 3
n_steps: 512
n_epochs: 4
batch_size: 256
gamma: 0.9
gae_lambda: 0.95
ent_coef: 0.0
lr: 3.0e-4
shared_network: true
eval_every: 20000
eval_episodes: 10
