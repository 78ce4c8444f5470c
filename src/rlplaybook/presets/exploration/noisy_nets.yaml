# Cookbook: NoisyNets (DQN). Weight noise with sigma0 = 0.4 replaces epsilon.
noisy: true
noisy_sigma0: 0.4
exploration: greedy
