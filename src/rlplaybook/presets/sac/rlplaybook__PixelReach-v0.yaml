# Pixel SAC, DrQ-style (docs/dreamer.md, "Against model-free pixel baselines"): the pixel
# encoder trained by the critic loss, random shifts of up to 2 pixels on the 32x32 frames
# (DrQ's 4 on 84x84, scaled), tau 0.01 and a small initial temperature as in DrQ; 256x256
# heads and batch 64 keep one update near 30 ms on a CPU core. 500 random steps (10
# episodes) before learning. Seeds 0-2 reach -10 by 1,000 steps and end at -3.0 / -2.2 / -2.4.
total_steps: 3000
learning_starts: 500
batch_size: 64
hidden_sizes: [256, 256]
lr: 1.0e-3
tau: 0.01
alpha_init: 0.1
augment_shift: 2
image_features: 50
buffer_size: 100000
eval_every: 500
eval_episodes: 20
log_every: 500
