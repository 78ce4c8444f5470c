# Pixel SAC, DrQ-style, on the 64x64 grey swing-up (docs/dreamer.md, "Against model-free
# pixel baselines"): 3 stacked frames (one frame shows no speed), shifts of up to 4 pixels,
# tau 0.01 and a small initial temperature as in DrQ; 256x256 heads, batch 128 (DrQ: 512 /
# 256). 1,000 random steps (5 episodes) before learning. Seeds 0-2 swing the pole up by 3,000
# steps and end at -149 / -156 / -139.
total_steps: 8000
frame_stack: 3
learning_starts: 1000
batch_size: 128
hidden_sizes: [256, 256]
lr: 1.0e-3
tau: 0.01
alpha_init: 0.1
augment_shift: 4
image_features: 50
buffer_size: 100000
eval_every: 1000
eval_episodes: 10
log_every: 1000
