# Cookbook: count bonus (grid / discrete obs). beta / sqrt(N(s)), beta 0.1, bonus clipped to [0, 1].
bonus: count
bonus_beta: 0.1
bonus_clip: 1.0
