# Cookbook: counts for continuous obs via SimHash (k = 32 bits), beta 0.1 decaying to 0.
bonus: simhash
simhash_bits: 32
bonus_beta: 0.1
bonus_beta_final: 0.0
bonus_clip: 1.0
