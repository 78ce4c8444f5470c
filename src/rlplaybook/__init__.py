"""rlplaybook: the reinforcement-learning playbook as one library.

Layers (lower never imports higher): core -> envs, tabular -> nets, buffers -> algos ->
track -> experiment -> cli. See docs/architecture.md.
"""

__version__ = "0.1.0"
