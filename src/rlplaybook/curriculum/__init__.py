"""Curricula: difficulty-parameterized envs (`wrappers`), schedulers, the `curriculum` extension."""
