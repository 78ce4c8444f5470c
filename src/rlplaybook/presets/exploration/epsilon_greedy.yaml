# Cookbook: epsilon-greedy (DQN). eps 0.3 -> 0.05, linear over half the run (0.5M of 1M steps).
exploration: epsilon_greedy
epsilon_start: 0.3
epsilon_end: 0.05
exploration_fraction: 0.5
