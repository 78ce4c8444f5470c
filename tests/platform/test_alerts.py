"""Each alert rule fires on its pathology and stays quiet on a healthy stream; a real run
writes alerts.jsonl and counts them in summary.json."""

from __future__ import annotations

import json
import math

import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.track.alerts import AlertsBackend, AlertsConfig, build_rules


def feed(rows, total_steps=10_000, **cfg):
    printed = []
    backend = AlertsBackend(build_rules(AlertsConfig(**cfg), total_steps), None, printed.append)
    for step, row in rows:
        backend.write(row, step)
    return backend, printed


def rules_fired(rows, **kw):
    backend, _ = feed(rows, **kw)
    return [a.rule for a in backend.alerts]


def steady(key, value, n=10, start=0, every=100):
    return [(start + i * every, {key: value}) for i in range(n)]


def test_kl_spike():
    rows = [(i * 100, {"ppo/approx_kl": 0.01 + 0.001 * (i % 3)}) for i in range(10)]
    assert rules_fired(rows) == []
    assert rules_fired(rows + [(1100, {"ppo/approx_kl": 0.05})]) == ["kl_spike"]
    # 1.5x the median is under the 2x threshold
    assert rules_fired(rows + [(1100, {"ppo/approx_kl": 0.016})]) == []
    # a 3x jump of a tiny KL is below the absolute floor (alert_kl_floor=0.02): harmless
    small = [(i * 100, {"ppo/approx_kl": 0.003}) for i in range(10)]
    assert rules_fired(small + [(1100, {"ppo/approx_kl": 0.009})]) == []
    assert rules_fired(small + [(1100, {"ppo/approx_kl": 0.009})], alert_kl_floor=0.0) == ["kl_spike"]


def test_entropy_collapse_only_early():
    assert rules_fired([(1000, {"ppo/entropy": 0.01})]) == ["entropy_collapse"]
    assert rules_fired([(1000, {"a2c/entropy": 0.01})]) == ["entropy_collapse"]
    assert rules_fired([(9000, {"ppo/entropy": 0.01})]) == []  # late: converged, not collapsed
    assert rules_fired([(1000, {"ppo/entropy": 0.6})]) == []


def test_clip_fraction_near_zero_or_one_for_several_updates():
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=3)) == ["clip_fraction"]
    assert rules_fired(steady("ppo/clip_fraction", 0.97, n=3)) == ["clip_fraction"]
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=2)) == []  # not yet "several"
    assert rules_fired(steady("ppo/clip_fraction", 0.15, n=20)) == []


def test_sac_alpha_high_for_long():
    assert rules_fired(steady("sac/alpha", 1.5, n=20)) == ["alpha_high"]
    assert rules_fired(steady("sac/alpha", 1.5, n=19)) == []
    assert rules_fired(steady("sac/alpha", 0.2, n=50)) == []


def test_critic_loss_spike():
    rows = [(i * 100, {"sac/critic1_loss": 1.0 + 0.1 * (i % 2)}) for i in range(10)]
    assert rules_fired(rows) == []
    assert rules_fired(rows + [(1100, {"sac/critic1_loss": 30.0})]) == ["critic_spike"]
    assert rules_fired(rows + [(1100, {"sac/critic1_loss": 5.0})]) == []


def test_model_error_falling_while_return_flat():
    falling_flat = [(i * 100, {"model/one_step_loss": 1.0 - 0.07 * i, "episode/return_mean": 20.0 + 0.1 * (i % 2)})
                    for i in range(10)]
    assert rules_fired(falling_flat) == ["model_vs_return"]
    improving = [(i * 100, {"model/one_step_loss": 1.0 - 0.07 * i, "episode/return_mean": 20.0 + 10 * i})
                 for i in range(10)]
    assert rules_fired(improving) == []


def test_plan_value_diverging_from_realized_return():
    gap = [(i * 100, {"mpc/plan_value": 100.0 + 50 * i, "mpc/realized_return": 20.0}) for i in range(3)]
    assert rules_fired(gap) == ["plan_gap"]
    close = [(i * 100, {"mpc/plan_value": 21.0, "mpc/realized_return": 20.0}) for i in range(10)]
    assert rules_fired(close) == []


def test_dreamer_kl_collapse():
    assert rules_fired(steady("dreamer/kl", 1e-5, n=3)) == ["dreamer_kl"]
    assert rules_fired(steady("dreamer/kl", 1.2, n=10)) == []


def test_negative_explained_variance():
    assert rules_fired(steady("explained_variance", -0.3, n=3)) == ["negative_ev"]
    assert rules_fired(steady("explained_variance", -0.3, n=2) + steady("explained_variance", 0.4, n=5,
                                                                        start=300)) == []


def test_any_nan():
    assert rules_fired([(100, {"ppo/policy_loss": math.nan})]) == ["nan"]
    assert rules_fired([(100, {"optim/grad_norm": math.inf})]) == ["nan"]
    assert rules_fired([(100, {"ppo/policy_loss": 0.1, "optim/grad_norm": 3.0})]) == []


def test_one_alert_per_stretch_of_trouble_and_rearm():
    trouble = steady("explained_variance", -0.5, n=8)
    healthy = steady("explained_variance", 0.5, n=2, start=800)
    again = steady("explained_variance", -0.5, n=3, start=1000)
    backend, printed = feed(trouble + healthy + again)
    assert [a.rule for a in backend.alerts] == ["negative_ev", "negative_ev"]
    assert [a.step for a in backend.alerts] == [200, 1200]
    assert len(printed) == 2 and printed[0].startswith("ALERT [negative_ev] step 200:")
    assert backend.summary() == {"alerts/count": 2, "alerts/by_rule": {"negative_ev": 2}}


def test_thresholds_come_from_the_config():
    rows = steady("ppo/clip_fraction", 0.95, n=3)
    assert rules_fired(rows, alert_clip_high=0.99) == []
    assert rules_fired(rows, alert_patience=4) == []


@pytest.mark.parametrize("key,value", [("alert_kl_spike_factor", "0.5"), ("alert_early_frac", "1.5"),
                                       ("alert_patience", "0"), ("alerts", "maybe")])
def test_bad_alert_settings_are_config_errors(key, value):
    with pytest.raises(ConfigError, match=key):
        run.resolve("random", "CartPole-v1", sets={key: value})


def test_a_real_run_writes_alerts_and_summary(tmp_path):
    # a tiny entropy floor set above the random policy's own entropy: never met, so it
    # does not alert; the NaN rule is exercised on the metrics the run really logs
    spec = run.resolve("ppo", "CartPole-v1", sets={"n_envs": 2, "n_steps": 64, "eval_episodes": 2,
                                                   "alert_entropy_min": 5.0, "progress": "off",
                                                   "tensorboard": False},
                       flags={"total_steps": 512})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    lines = [json.loads(x) for x in open(f"{run_dir}/alerts.jsonl")]
    # log(2) = 0.693 < 5.0 from the first update on: one stretch of trouble, one alert
    assert [a["rule"] for a in lines].count("entropy_collapse") == 1
    assert lines[0]["time/steps"] == 128 and lines[0]["key"] == "ppo/entropy"
    assert summary["alerts/count"] == len(lines)
    assert summary["alerts/by_rule"]["entropy_collapse"] == 1
    assert json.load(open(f"{run_dir}/summary.json"))["alerts/count"] == len(lines)
    assert summary["memory/peak_rss_mb"] > 50 and summary["time/wall_clock"] > 0 and summary["time/fps"] > 0


def test_alerts_off_writes_nothing(tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={"alerts": "false", "eval_episodes": 1},
                       flags={"total_steps": 100})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    assert "alerts/count" not in summary
    assert not (tmp_path / "r" / "alerts.jsonl").exists()
