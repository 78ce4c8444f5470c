# A CPU-sized Dreamer for 32x32 PixelReach (docs/dreamer.md): small RSSM and conv nets,
# 16 x 16-frame batches, higher learning rates than Dreamer-V1's (it gets ~550 updates
# here, not ~10^6). 2,000 random steps and 300 pretraining updates give the model broad
# coverage before the actor acts: an actor that starts on a poor model drives into a wall,
# and a replay then filled with wall frames keeps the model poor everywhere else.
# gamma 0.9 keeps the untrained critic's tail V(s_H) from swamping the imagined rewards.
total_steps: 3000
learning_starts: 2000
pretrain_steps: 300
train_every: 4
batch_size: 16
sequence_length: 16
imagination_horizon: 15
gamma: 0.9
deter_size: 64
stoch_size: 16
hidden_size: 64
cnn_depth: 8
model_lr: 3.0e-3
actor_lr: 3.0e-4
critic_lr: 5.0e-4
log_every: 250
eval_episodes: 20
buffer_size: 10000  # frames; the 3,000-step run stores 3,060
