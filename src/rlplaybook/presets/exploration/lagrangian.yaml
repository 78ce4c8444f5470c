# Cookbook: safe exploration (Lagrangian). Penalty -lambda c_t, eta_lambda = 0.01, lambda >= 0.
# Set the limit for your env: --set cost_limit=D (without it the constraint stays off).
lagrangian: true
lagrangian_lr: 0.01
lagrange_init: 0.0
