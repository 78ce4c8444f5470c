"""Hierarchical RL with options (Sutton, Precup & Singh 1999; Bacon, Harb & Precup 2017).

numpy + scipy only, on the tabular stack: `Option` and the named option sets, exact
multi-time option models with SMDP value iteration (smdp.py), the SMDP and intra-option
Q-learners (learners.py) and tabular option-critic (option_critic.py). The deep
option-critic (deep_option_critic.py) is the one torch module here; nothing here imports it.
docs/hierarchical.md.
"""

from rlplaybook.hierarchy.options import OPTION_SETS, Option, option_set, primitive_options
from rlplaybook.hierarchy.smdp import (
    OptionModels,
    SMDPResult,
    interruption_policy,
    option_models,
    option_policy_values,
    smdp_value_iteration,
)

__all__ = [
    "OPTION_SETS",
    "Option",
    "OptionModels",
    "SMDPResult",
    "interruption_policy",
    "option_models",
    "option_policy_values",
    "option_set",
    "primitive_options",
    "smdp_value_iteration",
]
