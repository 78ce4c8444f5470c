# Cookbook: ICM curiosity. eta 1e-3, bonus normalised by its running std and clipped, beta decayed.
bonus: icm
curiosity_eta: 0.001
bonus_normalize: std
bonus_clip: 5.0
bonus_beta: 0.1
bonus_beta_final: 0.0
