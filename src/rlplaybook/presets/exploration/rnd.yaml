# Cookbook: RND (hard games). Normalised observations and bonus, refreshing FIFO, layer-norm predictor.
bonus: rnd
bonus_normalize: std
bonus_clip: 5.0
bonus_beta: 0.1
bonus_buffer_size: 10000
