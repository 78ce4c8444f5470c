# PPO from 32x32 frames through the shared CNN (one trunk for actor and critic, as SB3's
# CnnPolicy): 8 envs x 128 steps, 4 epochs of 256, no entropy bonus (the reward is dense).
# Seeds 0-2 end at -14.8 / -4.8 / -4.9 after 100k env steps (docs/dreamer.md, "Against model-free
# pixel baselines").
n_envs: 8
total_steps: 100000
n_steps: 128
n_epochs: 4
batch_size: 256
ent_coef: 0.0
shared_network: true
eval_every: 10000
eval_episodes: 20
