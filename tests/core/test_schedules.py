import pytest

from rlplaybook.core.schedules import anneal


def test_linear_and_exponential_and_cosine_hit_their_endpoints():
    for kind in ("linear", "exponential", "cosine"):
        assert anneal(kind, 1.0, 0.05, 0.0) == pytest.approx(1.0)
        assert anneal(kind, 1.0, 0.05, 1.0) == pytest.approx(0.05)
        assert anneal(kind, 1.0, 0.05, 7.0) == pytest.approx(0.05)  # clipped past the end


def test_exponential_is_geometric():
    # eps_t = eps_0 * d^t with d = (end/start)^(1/T): halfway is the geometric mean
    assert anneal("exponential", 1.0, 0.01, 0.5) == pytest.approx(0.1)


def test_unknown_schedule_is_named():
    with pytest.raises(ValueError, match="'step'"):
        anneal("step", 1.0, 0.0, 0.5)
