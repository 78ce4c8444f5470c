"""Offline RL: Minari datasets (datasets.py), recording a policy into one (collect.py), the
Trainer's dataset collector (collector.py) and the algorithms that learn from a fixed dataset
(bc.py, td3bc.py, iql.py, cql.py on base.py; cql_discrete.py on base.py and
algos/dqn.py; mopo.py, morel.py on base.py and
model_based/mbpo.py). docs/offline.md.

Layers: datasets.py sits on core/ (numpy + minari); the algorithms on algos/off_policy.py
(mopo.py and morel.py also on model_based/, which never imports this package);
collect.py and collector.py on experiment/ (run.py imports them only for a run with a
dataset), so nothing below experiment/ imports this package."""

# the registered algorithms that learn from --dataset (their class says `offline = True`)
OFFLINE_ALGORITHMS = ("bc", "cql", "discrete-cql", "iql", "mopo", "morel", "td3bc")
