# The PixelReach preset's CPU-sized Dreamer on the 64x64 grey swing-up (docs/dreamer.md), with
# gamma 0.99 (a swing-up pays off tens of steps after the pumping that earns it) and 1,000
# random steps (5 episodes) before learning; one frame per step, the RSSM infers the speed.
# Seeds 0-2 end at -718 / -785 / -321 after 10k steps, where pixel SAC swings up by 3k: this
# CPU-sized model is not a strong swing-up learner yet (docs/dreamer.md, "Against model-free
# pixel baselines").
total_steps: 10000
learning_starts: 1000
pretrain_steps: 100
train_every: 4
batch_size: 16
sequence_length: 16
imagination_horizon: 15
gamma: 0.99
deter_size: 64
stoch_size: 16
hidden_size: 64
cnn_depth: 8
model_lr: 3.0e-3
actor_lr: 3.0e-4
critic_lr: 5.0e-4
log_every: 1000
eval_every: 1000
eval_episodes: 10
buffer_size: 20000
