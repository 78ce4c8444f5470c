"""The seed's sanity probes: every on-policy algorithm must solve each probe its spaces allow."""

import pytest

from rlplaybook.experiment.probe import applicable_probes, run_probe

ALGOS = ["ppo", "a2c", "reinforce"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_algorithm_passes_every_probe(algo):
    names = applicable_probes(algo)
    assert len(names) == 10  # five skills, discrete and continuous actions
    failures = [r["message"] for r in (run_probe(algo, n, seed=0) for n in names) if not r["passed"]]
    assert not failures, failures


def test_a_value_probe_fails_when_the_values_are_wrong(monkeypatch):
    """The judge must be able to fail: a critic that always says 0 misses V(0) = 1."""
    from rlplaybook.algos.ppo import PPO

    monkeypatch.setattr(PPO, "predict_values", lambda self, obs, state=None: obs[:, 0] * 0.0)
    result = run_probe("ppo", "Constant", seed=0, overrides={"total_steps": 256})
    assert not result["passed"] and "want 1.000" in result["message"]
