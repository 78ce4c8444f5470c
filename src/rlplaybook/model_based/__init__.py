"""Model-based RL: probabilistic dynamics ensembles, shooting planners, MPC and MBPO."""
