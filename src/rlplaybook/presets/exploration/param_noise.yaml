# Cookbook: parameter noise for policy gradients (PPO; Plappert et al. 2018). Each rollout acts
# with theta + sigma eps on the actor; sigma adapts (x or / 1.01) so the perturbed policy stays
# delta = 0.1 from the plain one (KL for discrete actions, mean-action RMS for Box).
param_noise: true
param_noise_std: 0.1
param_noise_delta: 0.1
param_noise_adapt: 1.01
