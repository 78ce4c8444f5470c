# Cookbook: softmax / Boltzmann (DQN). tau 1.0 -> 0.1 over half the run.
exploration: boltzmann
temperature_start: 1.0
temperature_end: 0.1
exploration_fraction: 0.5
