"""Each alert rule fires on its pathology and stays quiet on a healthy stream; a real run
writes alerts.jsonl and counts them in summary.json."""

from __future__ import annotations

import gzip
import json
import math
import os

import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.track.alerts import (
    GAUSS_ENTROPY_0,
    AlertsBackend,
    AlertsConfig,
    PolicyInfo,
    build_rules,
    policy_info,
    target_variance,
)

DISCRETE = PolicyInfo("discrete")


def agent_config(**fields):
    return type("Cfg", (), fields)


# Hopper-v5's action space with the Hopper preset's log_std_init = -2
HOPPER = policy_info(spaces.Box(-1.0, 1.0, (3,)), agent_config(log_std_init=-2.0, squash=False))


def feed(rows, total_steps=10_000, policy=None, target_kl=None, **cfg):
    printed = []
    backend = AlertsBackend(build_rules(AlertsConfig(**cfg), total_steps, policy, target_kl), None,
                            printed.append)
    for step, row in rows:
        backend.write(row, step)
    return backend, printed


def rules_fired(rows, **kw):
    backend, _ = feed(rows, **kw)
    return [a.rule for a in backend.alerts]


def steady(key, value, n=10, start=0, every=100):
    return [(start + i * every, {key: value}) for i in range(n)]


# ---- kl_spike ------------------------------------------------------------------------------

def test_kl_spike_ignores_a_healthy_runs_noise():
    # the shipped CartPole preset: per-update KL ~0.005 that now and then jumps 4-11x to
    # 0.02-0.05 (the old rule, 2x the median and above 0.02, raised 6 alerts on `make demo`)
    rng = np.random.default_rng(0)
    kls = rng.uniform(0.001, 0.01, size=300)
    kls[::25] = [0.03, 0.047, 0.036, 0.024, 0.023, 0.053, 0.024, 0.04, 0.05, 0.03, 0.02, 0.045]
    assert rules_fired([(i * 256, {"ppo/approx_kl": float(k)}) for i, k in enumerate(kls)]) == []


def test_kl_spike_fires_on_too_large_steps():
    quiet = [(i * 100, {"ppo/approx_kl": 0.01 + 0.001 * (i % 3)}) for i in range(30)]
    assert rules_fired(quiet + [(3100, {"ppo/approx_kl": 0.5})]) == ["kl_spike"]
    # above the floor but under 2x the floor: not a spike by itself...
    assert rules_fired(quiet + [(3100, {"ppo/approx_kl": 0.15})]) == []
    # ...unless it lasts `alert_patience` updates
    lasting = [(3100 + i * 100, {"ppo/approx_kl": 0.15}) for i in range(3)]
    assert rules_fired(quiet + lasting) == ["kl_spike"]
    # no history needed: lr = 0.5 on CartPole gives 92.6 nats at the first update
    backend, printed = feed([(256, {"ppo/approx_kl": 92.6})])
    assert [a.rule for a in backend.alerts] == ["kl_spike"]
    assert "926.0x the floor 0.1" in printed[0]


def test_kl_spike_in_a_loud_run_is_judged_against_its_median():
    # KL ~1 throughout: one stretch of trouble, one alert; 1.5 is no spike against a median
    # of 1.05, and once the KL has been quiet a jump to 5 is judged against that median
    loud = [(i * 100, {"ppo/approx_kl": 1.0 + 0.1 * (i % 2)}) for i in range(10)]
    backend, _ = feed(loud + [(1000, {"ppo/approx_kl": 1.5})])
    assert [a.step for a in backend.alerts] == [0]
    calm = [(1100, {"ppo/approx_kl": 0.05})]
    backend, printed = feed(loud + calm + [(1200, {"ppo/approx_kl": 1.5}), (1300, {"ppo/approx_kl": 5.0})])
    assert [a.step for a in backend.alerts] == [0, 1300]
    assert "its running median 1.05" in printed[1]


def test_kl_floor_from_config_and_target_kl():
    lasting = [(i * 100, {"ppo/approx_kl": 0.15}) for i in range(3)]
    assert rules_fired(lasting) == ["kl_spike"]
    assert rules_fired(lasting, alert_kl_floor=0.2) == []
    # a run that allows KL 0.1 on purpose (target_kl early stopping) is judged at 2x it
    assert rules_fired(lasting, target_kl=0.1) == []
    assert rules_fired(lasting, target_kl=0.01) == ["kl_spike"]  # never below alert_kl_floor
    assert rules_fired([(i * 100, {"ppo/approx_kl": 0.25}) for i in range(3)], target_kl=0.1) == ["kl_spike"]


# ---- entropy_collapse ----------------------------------------------------------------------

def test_entropy_collapse_of_a_discrete_policy():
    assert rules_fired([(1000, {"ppo/entropy": 0.01})], policy=DISCRETE) == ["entropy_collapse"]
    assert rules_fired([(1000, {"a2c/entropy": 0.01})], policy=DISCRETE) == ["entropy_collapse"]
    start = [(100, {"ppo/entropy": 0.69})]
    assert rules_fired(start + [(9000, {"ppo/entropy": 0.01})], policy=DISCRETE) == []  # late: converged
    assert rules_fired([(1000, {"ppo/entropy": 0.6})], policy=DISCRETE) == []
    # healthy CartPole: log 2 falling to 0.24 by the end
    healthy = [(i * 256, {"ppo/entropy": 0.69 - 0.45 * i / 390}) for i in range(390)]
    assert rules_fired(healthy, total_steps=100_000, policy=DISCRETE) == []


def test_a_gaussian_policy_is_judged_against_its_initial_entropy():
    # Hopper's preset: std 0.135 from the start, H = 3 (1.419 - 2) = -1.74 nats, which the old
    # absolute rule (H < 0.05) called a collapse at the first update. Healthy: std -30%.
    assert HOPPER.kind == "gaussian" and HOPPER.dims == 3 and HOPPER.action_range == pytest.approx(2.0)
    h0 = HOPPER.initial_entropy
    assert h0 == pytest.approx(3 * (GAUSS_ENTROPY_0 - 2.0)) and h0 < 0.05
    healthy = [(512 * (i + 1), {"ppo/entropy": h0 + 3 * math.log(1 - 0.3 * i / 100)}) for i in range(100)]
    assert rules_fired(healthy, total_steps=1_000_000, policy=HOPPER) == []
    # collapse: the std shrinks 20x (3 nats per dimension) within the first 25%
    collapsing = [(512 * (i + 1), {"ppo/entropy": h0 - 3 * 3.0 * i / 50}) for i in range(51)]
    assert rules_fired(collapsing, total_steps=1_000_000, policy=HOPPER) == ["entropy_collapse"]
    # (at std 0.02, 1% of the range, before the 10x fall); the fall alone, with that arm off:
    backend, printed = feed(collapsing, total_steps=1_000_000, policy=HOPPER, alert_entropy_std_frac=0.0)
    assert [a.rule for a in backend.alerts] == ["entropy_collapse"]
    assert "fell 2.34 nats per action dimension" in printed[0] and "shrank 10.4x" in printed[0]
    # the first logged value may already be collapsed (a huge lr): the entropy at init,
    # from log_std_init, is the reference
    assert rules_fired([(512, {"ppo/entropy": h0 - 3 * 2.5})], total_steps=1_000_000,
                       policy=HOPPER) == ["entropy_collapse"]
    # the same fall late in training is convergence
    late = [(512, {"ppo/entropy": h0}), (900_000, {"ppo/entropy": -12.0})]
    assert rules_fired(late, total_steps=1_000_000, policy=HOPPER) == []
    assert rules_fired(collapsing, total_steps=1_000_000, policy=HOPPER, alert_entropy_drop=5.0,
                       alert_entropy_std_frac=0.0) == []


def test_a_gaussian_std_that_is_a_sliver_of_the_action_range():
    # log_std_init = -6 on Pendulum (torque in [-2, 2]): std 0.0025, 0.06% of the range from
    # the first update on (no fall to see). The first update is judged even when the run's
    # early window (25% of 8192 steps) ends before it.
    tiny = policy_info(spaces.Box(-2.0, 2.0, (1,)), agent_config(log_std_init=-6.0))
    h = tiny.initial_entropy
    assert h == pytest.approx(GAUSS_ENTROPY_0 - 6.0)
    backend, printed = feed([(4096, {"ppo/entropy": h})], total_steps=8192, policy=tiny)
    assert [a.rule for a in backend.alerts] == ["entropy_collapse"]
    assert "0.062% of the action range 4" in printed[0] and "the first update" in printed[0]
    assert rules_fired([(4096, {"ppo/entropy": h})], total_steps=8192, policy=tiny,
                       alert_entropy_std_frac=0.0) == []
    # log_std_init = -2 there: std 0.135, 3.4% of the range: fine
    ok = policy_info(spaces.Box(-2.0, 2.0, (1,)), agent_config(log_std_init=-2.0))
    assert rules_fired([(4096, {"ppo/entropy": ok.initial_entropy})], total_steps=8192, policy=ok) == []


def test_policy_info_of_spaces():
    assert policy_info(spaces.Discrete(4)).kind == "discrete"
    assert policy_info(spaces.MultiDiscrete([2, 3])).kind == "discrete"
    unbounded = policy_info(spaces.Box(-np.inf, np.inf, (2, 3)))
    assert unbounded.kind == "gaussian" and unbounded.dims == 6 and unbounded.action_range is None
    assert unbounded.initial_entropy is None  # no agent config: the first value is the reference
    squashed = policy_info(spaces.Box(-1, 1, (2,)), agent_config(log_std_init=0.0, squash=True))
    assert squashed.initial_entropy is None  # tanh changes the entropy: no closed form
    assert policy_info(None).kind is None
    # unknown kind: only the relative drop, as if one dimension
    assert rules_fired([(100, {"ppo/entropy": -3.0})]) == []
    assert rules_fired([(100, {"ppo/entropy": 1.0}), (200, {"ppo/entropy": -2.0})]) == ["entropy_collapse"]


# ---- the other persistent and spike rules --------------------------------------------------

def test_clip_fraction_near_zero_or_one_for_several_updates():
    # updates of 100 steps each, judged one by one (alert_clip_samples=1; pooling: below)
    one = {"alert_clip_samples": 1}
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=13), **one) == ["clip_fraction"]
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=3), alert_clip_warmup=0, **one) == ["clip_fraction"]
    assert rules_fired(steady("ppo/clip_fraction", 0.97, n=3)) == ["clip_fraction"]  # near 1: from the start
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=2), alert_clip_warmup=0, **one) == []  # not yet "several"
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=13)) == []  # pooled: 1,024 steps not yet seen
    assert rules_fired(steady("ppo/clip_fraction", 0.0, n=14)) == ["clip_fraction"]
    assert rules_fired(steady("ppo/clip_fraction", 0.15, n=20)) == []


def test_clip_fraction_near_zero_is_by_design_early_and_once_the_lr_is_annealed():
    # RL-Zoo's PPO Acrobot-v1 (the preset, greedy -98): clip 0 in its first 3 updates, ~0.5% all
    # run, 0 again as the linear schedule takes lr 3e-4 towards 0
    start = [(4096 * (i + 1), {"ppo/clip_fraction": 0.0, "optim/lr_policy": 3e-4}) for i in range(3)]
    middle = [(4096 * (i + 4), {"ppo/clip_fraction": 0.005, "optim/lr_policy": 3e-4 * (1 - i / 240)})
              for i in range(160)]
    end = [(4096 * (i + 164), {"ppo/clip_fraction": 0.0, "optim/lr_policy": 3e-4 * (0.33 - i / 240)})
           for i in range(70)]
    assert rules_fired(start + middle + end) == []
    # the same zeros while the lr is still at its start: steps too timid
    timid = [(step, {**row, "optim/lr_policy": 3e-4}) for step, row in end]
    assert rules_fired(start + middle + timid) == ["clip_fraction"]
    assert rules_fired(start + middle + end, alert_clip_lr_frac=0.0) == ["clip_fraction"]


def test_small_steps_that_get_somewhere_are_not_too_timid():
    # Acrobot's first updates: clip 0 while the return climbs from -500 (the real stream:
    # -479, -454, -434 at updates 11-13); the same clip fraction with a flat return alerts
    climbing = [(4096 * i, {"ppo/clip_fraction": 0.0, "episode/return_mean": -500.0 + 25 * max(0, i - 10)})
                for i in range(1, 20)]
    assert rules_fired(climbing) == []
    flat = [(step, {**row, "episode/return_mean": -500.0}) for step, row in climbing]
    assert rules_fired(flat) == ["clip_fraction"]
    assert rules_fired(climbing, alert_return_flat=10.0) == ["clip_fraction"]


def test_sac_alpha_high_for_long():
    # three logged updates running (SAC logs every 1,000 env steps: 20 would outlast a Pendulum run)
    assert rules_fired(steady("sac/alpha", 1.5, n=3)) == ["alpha_high"]
    assert rules_fired(steady("sac/alpha", 1.5, n=2)) == []
    assert rules_fired(steady("sac/alpha", 1.5, n=19), alert_alpha_patience=20) == []
    assert rules_fired(steady("sac/alpha", 0.2, n=50)) == []


def test_critic_loss_spike():
    rows = [(i * 100, {"sac/critic1_loss": 1.0 + 0.1 * (i % 2)}) for i in range(10)]
    assert rules_fired(rows) == []
    assert rules_fired(rows + [(1100, {"sac/critic1_loss": 30.0})]) == ["critic_spike"]
    assert rules_fired(rows + [(1100, {"sac/critic1_loss": 5.0})]) == []


def test_a_critic_spike_is_judged_against_the_value_scale():
    # DQN MountainCar reaching the flag for the first time (a healthy preset run, seed 0): the
    # loss jumps from ~1e-4 to 0.14 while Q ~ -45, TD errors ~1% of the value: not a spike
    quiet = [(i * 1000, {"dqn/loss": 1.3e-4 * (1 + 0.2 * (i % 3)), "dqn/q_mean": -45.0}) for i in range(10)]
    flag = [(10_000, {"dqn/loss": 0.144, "dqn/q_mean": -46.0})]
    assert rules_fired(quiet + flag) == []
    # the same jump where the loss is large against Q: fires; so does a critic off by its own scale
    assert rules_fired(quiet + [(10_000, {"dqn/loss": 40.0, "dqn/q_mean": -46.0})]) == ["critic_spike"]
    near_zero_q = [(i * 1000, {"dqn/loss": 1.3e-4, "dqn/q_mean": -0.5}) for i in range(10)]
    assert rules_fired(near_zero_q + [(10_000, {"dqn/loss": 0.144, "dqn/q_mean": -0.5})]) == ["critic_spike"]
    # the threshold is a field; 0 restores the median-only rule
    assert rules_fired(quiet + flag, alert_critic_rel=0.0) == ["critic_spike"]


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


# ---- negative_ev ---------------------------------------------------------------------------

def ev_rows(evs, adv_std=1.0, start=0, every=256):
    """Updates of `every` env steps; adv_std=None: an algorithm that logs no adv/std (REINFORCE)."""
    extra = {} if adv_std is None else {"adv/std": adv_std}
    return [(start + i * every, {"explained_variance": ev, **extra}) for i, ev in enumerate(evs)]


def test_negative_explained_variance():
    # updates of 256 env steps, each its own pool (alert_ev_samples=256)
    warm = ev_rows([0.5] * 10)
    assert rules_fired(warm + ev_rows([-0.3] * 3, start=2560), alert_ev_samples=256) == ["negative_ev"]
    assert rules_fired(warm + ev_rows([-0.3] * 2 + [0.4] * 5, start=2560), alert_ev_samples=256) == []
    # a critic that never trains (vf_coef = 0): EV just under 0 from the start, targets varying
    dead = ev_rows([-0.03 - 0.01 * (i % 3) for i in range(20)])
    backend, printed = feed(dead, alert_ev_samples=256)
    assert [a.step for a in backend.alerts] == [12 * 256]  # after the 10-update warm-up
    assert "value-target variance 0.9" in printed[0]
    # pooled over the default 1,024 env steps (4 updates here) the warm-up is 10 pools long
    backend, printed = feed(ev_rows([-0.03 - 0.01 * (i % 3) for i in range(60)]))
    assert [a.step for a in backend.alerts] == [42 * 256]
    assert "pooled over the last 1024 env steps" in printed[0]


def test_negative_ev_needs_more_than_a_constant_baselines_noise():
    # REINFORCE CartPole (the preset, greedy 442): its baseline is nearly constant, pooled EV
    # -0.017 to 0.022 after the warm-up; a dead A2C critic (vf_coef=0) reads -0.063 to -0.024
    constant = ev_rows([-0.012, -0.017, -0.004, 0.01] * 30, adv_std=None)
    assert rules_fired(constant) == []
    assert rules_fired(constant, alert_ev_floor=0.0) == ["negative_ev"]
    assert rules_fired(ev_rows([-0.04, -0.03, -0.05] * 40)) == ["negative_ev"]


def test_negative_ev_is_pooled_over_small_updates():
    # A2C CartPole: 8 envs x 5 steps, 40 transitions an update, EV flipping sign by chance
    # around a positive mean (a healthy run); per update, three negatives in a row are common
    noisy = ev_rows([-0.2, -0.3, -0.1, 0.6, 0.5, 0.4] * 60, every=40)
    assert len(rules_fired(noisy, alert_ev_samples=40)) > 50  # one alert for every stretch
    assert rules_fired(noisy) == []
    # a dead critic whose EV is negative on average but positive one update in three: never
    # three negatives in a row, so only the pooled EV sees it
    dead = ev_rows([-0.1, -0.2, 0.05] * 120, every=40)
    assert rules_fired(dead, alert_ev_samples=40) == []
    assert rules_fired(dead) == ["negative_ev"]


def test_negative_ev_ignored_early_and_when_targets_are_near_constant():
    # the first updates: random critic, moving targets (make demo: negative at steps 512-1280)
    early = ev_rows([0.04, -0.14, -0.4, -0.3, -0.31, 0.04, 0.14, 0.27])
    assert rules_fired(early, alert_ev_samples=256) == []
    assert rules_fired(early, alert_ev_warmup=0, alert_ev_samples=256) == ["negative_ev"]
    # converged CartPole: every episode reaches the 500-step limit and the returns are ~constant,
    # Var[targets] ~1e-6 against a peak ~200: EV swings to -2 and back, noise
    learning = ev_rows([0.9] * 20, adv_std=4.0)  # Var[R] = 16 / 0.1 = 160
    converged = ev_rows([-0.5, -2.0, -0.9, 0.3, -1.2, -0.8, -0.4] * 10, adv_std=0.0015, start=20 * 256)
    assert rules_fired(learning + converged, alert_ev_samples=256) == []
    assert "negative_ev" in rules_fired(learning + converged, alert_ev_var_frac=0.0, alert_ev_samples=256)
    # the same negative EV with targets as spread as before: alerts
    spread = ev_rows([-0.5] * 3, adv_std=5.0, start=20 * 256)
    assert rules_fired(learning + spread, alert_ev_samples=256) == ["negative_ev"]
    # without adv/std (REINFORCE) the variance is unknown: judged after the warm-up
    assert rules_fired(steady("explained_variance", -0.3, n=12), alert_ev_samples=100) == []
    assert rules_fired(steady("explained_variance", -0.3, n=13), alert_ev_samples=100) == ["negative_ev"]


def test_target_variance_from_rollout_statistics():
    rng = np.random.default_rng(1)
    returns = rng.normal(5.0, 3.0, 1000)
    values = returns + rng.normal(0.0, 4.0, 1000)  # a poor critic: EV < 0
    adv = returns - values  # GAE: R = A + V
    ev = 1.0 - np.var(returns - values) / np.var(returns)
    assert ev < 0
    assert target_variance({"adv/std": float(adv.std())}, float(ev)) == pytest.approx(np.var(returns), rel=1e-9)
    assert target_variance({"value/target_var": 2.5, "adv/std": 9.0}, -1.0) == 2.5  # logged wins
    assert target_variance({}, -1.0) is None


# ---- the backend -----------------------------------------------------------------------------

def test_any_nan():
    assert rules_fired([(100, {"ppo/policy_loss": math.nan})]) == ["nan"]
    assert rules_fired([(100, {"optim/grad_norm": math.inf})]) == ["nan"]
    assert rules_fired([(100, {"ppo/policy_loss": 0.1, "optim/grad_norm": 3.0})]) == []


def test_one_alert_per_stretch_of_trouble_and_rearm():
    trouble = steady("explained_variance", -0.5, n=8)
    healthy = steady("explained_variance", 0.5, n=3, start=800)
    again = steady("explained_variance", -0.5, n=3, start=1100)
    backend, printed = feed(trouble + healthy + again, alert_ev_warmup=0, alert_ev_samples=100)
    assert [a.rule for a in backend.alerts] == ["negative_ev", "negative_ev"]
    assert [a.step for a in backend.alerts] == [200, 1300]
    assert len(printed) == 2 and printed[0].startswith("ALERT [negative_ev] step 200:")
    assert backend.summary() == {"alerts/count": 2, "alerts/by_rule": {"negative_ev": 2}}


def test_a_flickering_signal_is_one_stretch_of_trouble():
    # clip fraction at 0 with a one-update blip every fourth update (PPO MountainCar-v0 with
    # RL-Zoo's settings): re-arming after one quiet event alerted 60+ times in one run
    # (each update judged on its own, alert_clip_samples=1, as these updates span 256 steps)
    flicker = [(i * 256, {"ppo/clip_fraction": 0.01 if i % 4 == 3 else 0.0}) for i in range(400)]
    assert [a.step for a in feed(flicker, alert_clip_samples=1)[0].alerts] == [14 * 256]  # after the warm-up
    # it ends once the clip fraction has been healthy for `patience` updates running
    healthy = [(400 * 256 + i * 256, {"ppo/clip_fraction": 0.2}) for i in range(3)]
    again = [(403 * 256 + i * 256, {"ppo/clip_fraction": 0.0}) for i in range(3)]
    fired = feed(flicker + healthy + again, alert_clip_samples=1)[0].alerts
    assert [a.step for a in fired] == [14 * 256, 405 * 256]


def test_the_clip_fraction_of_tiny_updates_is_judged_pooled():
    # RL-Zoo's PPO MountainCarContinuous-v0: 8-step rollouts, so each update's clip fraction is
    # a multiple of 1/8, 0 on about half the updates of a healthy run (which ends at 92)
    rng = np.random.default_rng(0)
    healthy = [(8 * (i + 1), {"ppo/clip_fraction": 0.125 * float(rng.random() < 0.6)}) for i in range(600)]
    assert feed(healthy, alert_clip_samples=1)[0].alerts  # judged update by update: cries wolf
    assert not feed(healthy)[0].alerts  # pooled over 1,024 steps (~0.07): healthy
    timid = [(8 * (i + 1), {"ppo/clip_fraction": 0.0}) for i in range(600)]
    alerts = feed(timid)[0].alerts
    assert [a.rule for a in alerts] == ["clip_fraction"]
    assert "pooled over the last 1024 env steps" in alerts[0].message


def test_an_event_without_the_rules_keys_does_not_rearm_it():
    # SAC: an evaluation line between two training lines is not a recovery of alpha
    high = steady("sac/alpha", 1.5, n=3, every=1000)
    evaluation = [(3500, {"eval/return_mean": -1200.0})]
    more = steady("sac/alpha", 1.5, n=2, start=4000, every=1000)
    backend, _ = feed(high + evaluation + more)
    assert [(a.rule, a.step) for a in backend.alerts] == [("alpha_high", 2000)]


def test_thresholds_come_from_the_config():
    rows = steady("ppo/clip_fraction", 0.95, n=3)
    assert rules_fired(rows, alert_clip_high=0.99) == []
    assert rules_fired(rows, alert_patience=4) == []


def test_real_ppo_streams():
    """The rules' keys from two real PPO CartPole-v1 runs (rounded to 5 digits): the `make
    demo` preset at seed 1 (greedy return 500; the old rules raised 14 negative_ev and 1
    kl_spike on it) and the same preset with lr=0.5 (greedy return 53 after 30k steps)."""
    path = os.path.join(os.path.dirname(__file__), "data", "ppo_alert_streams.json.gz")
    with gzip.open(path, "rt", encoding="utf-8") as fh:
        streams = json.load(fh)

    def by_rule(rows, total_steps):
        backend, _ = feed([(r["time/steps"], r) for r in rows], total_steps=total_steps, policy=DISCRETE)
        return backend.summary()["alerts/by_rule"]

    assert len(streams["ppo_cartpole_demo_s1"]) == 390
    assert by_rule(streams["ppo_cartpole_demo_s1"], 100_000) == {}
    broken = by_rule(streams["ppo_cartpole_lr0.5"], 30_000)
    assert broken["entropy_collapse"] == 1 and broken["kl_spike"] >= 10 and broken["clip_fraction"] >= 1


@pytest.mark.parametrize("key,value", [("alert_kl_spike_factor", "0.5"), ("alert_early_frac", "1.5"),
                                       ("alert_patience", "0"), ("alerts", "maybe"),
                                       ("alert_kl_floor", "-0.1"), ("alert_ev_warmup", "-1"),
                                       ("alert_ev_var_frac", "1.5"), ("alert_entropy_drop", "-1"),
                                       ("alert_entropy_std_frac", "x"), ("alert_ev_samples", "0"),
                                       ("alert_critic_rel", "-1"), ("alert_ev_floor", "0.5"),
                                       ("alert_clip_warmup", "-1"), ("alert_clip_lr_frac", "2")])
def test_bad_alert_settings_are_config_errors(key, value):
    with pytest.raises(ConfigError, match=key):
        run.resolve("random", "CartPole-v1", sets={key: value})


# ---- real runs -----------------------------------------------------------------------------

def test_a_real_run_writes_alerts_and_summary(tmp_path):
    # a discrete entropy floor set above the policy's own entropy (log 2 = 0.693 < 5.0)
    spec = run.resolve("ppo", "CartPole-v1", sets={"n_envs": 2, "n_steps": 64, "eval_episodes": 2,
                                                   "alert_entropy_min": 5.0, "progress": "off",
                                                   "tensorboard": False},
                       flags={"total_steps": 512})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    lines = [json.loads(x) for x in open(f"{run_dir}/alerts.jsonl")]
    # below the floor from the first update on: one stretch of trouble, one alert
    assert [a["rule"] for a in lines].count("entropy_collapse") == 1
    assert lines[0]["time/steps"] == 128 and lines[0]["key"] == "ppo/entropy"
    assert summary["alerts/count"] == len(lines)
    assert summary["alerts/by_rule"]["entropy_collapse"] == 1
    assert json.load(open(f"{run_dir}/summary.json"))["alerts/count"] == len(lines)
    assert summary["memory/peak_rss_mb"] > 50 and summary["time/wall_clock"] > 0 and summary["time/fps"] > 0


@pytest.mark.parametrize("log_std_init,fired", [(-2.0, []), (-6.0, ["entropy_collapse"])])
def test_a_real_gaussian_run_judges_entropy_by_its_action_space(tmp_path, log_std_init, fired):
    # the extension learns the action space (Pendulum: Box(-2, 2, (1,))) from the agent it is
    # built with, and the initial entropy from log_std_init
    spec = run.resolve("ppo", "Pendulum-v1", sets={"n_envs": 1, "n_steps": 64, "batch_size": 32,
                                                   "n_epochs": 1, "eval_episodes": 1, "progress": "off",
                                                   "tensorboard": False, "log_std_init": log_std_init},
                       flags={"total_steps": 256})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    entropy = [json.loads(x)["ppo/entropy"] for x in open(f"{run_dir}/metrics.jsonl") if "ppo/entropy" in x]
    assert len(entropy) == 4 and max(entropy) < 0.05  # the old absolute rule fired on both
    assert [r for r in summary.get("alerts/by_rule", {}) if r == "entropy_collapse"] == fired


def test_the_extension_reads_the_action_space_off_a_probe_env_without_an_agent(tmp_path):
    # Ray runs build their agents without extensions, so wrap_agent never sees the space
    from rlplaybook.experiment.platform import AlertsExtension
    from rlplaybook.track.alerts import EntropyCollapseRule, KLSpikeRule

    spec = run.resolve("ppo", "Pendulum-v1", sets={"log_std_init": -1.0, "target_kl": 0.08})
    ext = AlertsExtension(spec.sections["alerts"], spec)
    rules = {type(r): r for r in ext.backends(str(tmp_path))[0].rules}
    policy = rules[EntropyCollapseRule].policy
    assert (policy.kind, policy.dims, policy.action_range) == ("gaussian", 1, 4.0)
    assert policy.initial_entropy == pytest.approx(GAUSS_ENTROPY_0 - 1.0)
    assert rules[KLSpikeRule].floor == pytest.approx(0.16)  # 2 x target_kl


def test_alerts_off_writes_nothing(tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={"alerts": "false", "eval_episodes": 1},
                       flags={"total_steps": 100})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    assert "alerts/count" not in summary
    assert not (tmp_path / "r" / "alerts.jsonl").exists()
