# Cookbook: pseudo-counts (large obs). Density-model N^, beta 0.1 (tune so intrinsic ~ 10-30% early).
bonus: pseudocount
bonus_beta: 0.1
bonus_clip: 1.0
