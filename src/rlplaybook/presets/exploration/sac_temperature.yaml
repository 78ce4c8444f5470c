# Cookbook: SAC temperature. Learned alpha towards H_target = -action_dim, clamped.
learn_alpha: true
target_entropy: null
alpha_min: 0.0001
alpha_max: 10.0
