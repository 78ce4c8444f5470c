# Cookbook: RND for PPO as Burda et al. 2018 build it: separate extrinsic (episodic, gamma
# 0.999) and intrinsic (non-episodic, gamma_int 0.99) value heads, A = 2 A_ext + 1 A_int.
# Long-episode (Atari) settings; on 11-step deep sea gamma_int 0.9 did better (docs/exploration.md).
bonus: rnd
bonus_beta: 0.5
int_value_head: true
gamma: 0.999
gamma_int: 0.99
ext_adv_coef: 2.0
int_adv_coef: 1.0
