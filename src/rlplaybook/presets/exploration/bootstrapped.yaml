# Cookbook: Bootstrapped DQN. 10 heads on a shared body, mask p = 0.8, one head per episode.
bootstrap_heads: 10
bootstrap_mask_p: 0.8
exploration: greedy
