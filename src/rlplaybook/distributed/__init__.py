"""Distributed rollouts on Ray: env-runner actors feeding one learner (see rollouts.py)."""
