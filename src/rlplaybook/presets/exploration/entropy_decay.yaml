# Cookbook: entropy bonus (PPO / A2C). c_e 0.05 -> 0.01 linearly over the run.
ent_coef: 0.05
ent_coef_final: 0.01
