"""Alerts: the seed's dashboard warnings as rules watching the metric stream.

Each rule sees every Logger event (the same flat dict the files get) and says whether its
pathology is present now. An alert is raised when a rule goes from quiet to firing, so a
stretch of trouble prints one line, not one per update; the rule re-arms once the signal
recovers. Raised alerts are printed, appended to `alerts.jsonl` and counted in the run's
`summary.json`.

Rules (seed, "Recommended Dashboards" and "Diagnostics & Debugging"):

  kl_spike          KL_t > kl_spike_factor * median(KL_<t) and KL_t > kl_floor
                                                                    (PPO: too-large steps)
  entropy_collapse  H_t < entropy_min while steps < early_frac * T  (premature collapse)
  clip_fraction     f_clip < clip_low or > clip_high, `patience` updates running
  alpha_high        SAC alpha > alpha_max for `alpha_patience` updates running
  critic_spike      critic loss > critic_spike_factor * median(earlier losses)
  model_vs_return   model/one_step_loss fell by model_drop over `window` events while
                    episode/return_mean moved less than return_flat (relative)
  plan_gap          |plan_value - realized_return| / (|realized_return| + 1) > plan_gap,
                    `patience` events running
  dreamer_kl        dreamer/kl < dreamer_kl_min for `patience` events running (posterior collapse)
  negative_ev       explained_variance < 0 for `patience` updates running
  nan               any metric is NaN or infinite
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.config import param
from rlplaybook.track.logger import read_jsonl

ENTROPY_KEYS = ("ppo/entropy", "a2c/entropy", "reinforce/entropy")
KL_KEYS = ("ppo/approx_kl", "ppo/kl_mean")
CRITIC_KEYS = ("sac/critic1_loss", "sac/critic2_loss", "td3/critic1_loss", "td3/critic2_loss",
               "dqn/loss")


@dataclass
class AlertsConfig:
    alerts: bool = param(True, "watch the metrics for the seed's pathologies (alerts.jsonl)")
    alert_kl_spike_factor: float = param(2.0, "KL spike: KL above this times its running median",
                                         min=1.0)
    alert_kl_floor: float = param(0.02, "KL spikes smaller than this are ignored (tiny steps are "
                                  "harmless, and their ratio is noisy)", min=0.0)
    alert_print: bool = param(True, "print each alert as it is raised (sweeps turn it off)")
    alert_entropy_min: float = param(0.05, "entropy collapse: policy entropy below this early on")
    alert_early_frac: float = param(0.25, "'early' = the first this fraction of total_steps",
                                    min=0.0, max=1.0)
    alert_clip_low: float = param(0.001, "clip fraction counts as near 0 below this", min=0.0, max=1.0)
    alert_clip_high: float = param(0.9, "clip fraction counts as near 1 above this", min=0.0, max=1.0)
    alert_alpha_max: float = param(1.0, "SAC temperature alpha above this for long", min=0.0)
    alert_alpha_patience: int = param(20, "updates alpha must stay high to count as 'long'", min=1)
    alert_critic_spike_factor: float = param(10.0, "critic loss above this times its running median",
                                             min=1.0)
    alert_model_drop: float = param(0.3, "model error counts as falling when it drops by this fraction",
                                    min=0.0, max=1.0)
    alert_return_flat: float = param(0.05, "return counts as flat when it moves less than this "
                                     "(relative to |return| + 1)", min=0.0)
    alert_plan_gap: float = param(0.5, "plan value vs realized return: relative gap that alerts",
                                  min=0.0)
    alert_dreamer_kl_min: float = param(1e-3, "Dreamer KL below this counts as collapsed", min=0.0)
    alert_patience: int = param(3, "events a persistent condition must last before it alerts", min=1)
    alert_window: int = param(10, "events in the model-error / return trend window", min=2)
    alert_min_history: int = param(5, "earlier values needed before a spike rule judges", min=1)


@dataclass
class Alert:
    rule: str
    key: str
    value: float
    step: int
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"time/steps": self.step, "rule": self.rule, "key": self.key,
                "value": self.value, "message": self.message}


class Rule:
    """`check(metrics, step)` -> (key, value, message) while the pathology is present, else None."""

    name = "rule"

    def check(self, metrics: Mapping[str, Any], step: int) -> tuple[str, float, str] | None:
        raise NotImplementedError


def _first(metrics: Mapping[str, Any], keys: tuple[str, ...]) -> tuple[str, float] | None:
    for key in keys:
        value = metrics.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return key, float(value)
    return None


class SpikeRule(Rule):
    """value > factor * running median of the earlier values of the same key."""

    def __init__(self, name: str, keys: tuple[str, ...], factor: float, min_history: int,
                 floor: float = 0.0, history: int = 200) -> None:
        self.name, self.keys, self.factor, self.min_history = name, keys, factor, min_history
        self.floor = floor
        self.history: dict[str, deque[float]] = {k: deque(maxlen=history) for k in keys}

    def check(self, metrics, step):
        hit = None
        for key in self.keys:
            found = _first(metrics, (key,))
            if found is None:
                continue
            past = self.history[key]
            if len(past) >= self.min_history:
                median = float(np.median(past))
                spike = found[1] > self.factor * median and found[1] > self.floor
                if median > 0 and spike and hit is None:
                    hit = (key, found[1], f"{key} = {found[1]:.4g} is {found[1] / median:.1f}x its "
                           f"running median {median:.4g} (threshold {self.factor:g}x)")
            past.append(found[1])
        return hit


class PersistentRule(Rule):
    """`bad(value)` true for `patience` consecutive events of the key."""

    def __init__(self, name: str, keys: tuple[str, ...], bad: Callable[[float], bool],
                 describe: Callable[[str, float, int], str], patience: int) -> None:
        self.name, self.keys, self.bad, self.describe, self.patience = name, keys, bad, describe, patience
        self.run = 0

    def check(self, metrics, step):
        found = _first(metrics, self.keys)
        if found is None:
            return None
        self.run = self.run + 1 if self.bad(found[1]) else 0
        if self.run >= self.patience:
            return found[0], found[1], self.describe(found[0], found[1], self.run)
        return None


class EarlyEntropyRule(Rule):
    name = "entropy_collapse"

    def __init__(self, threshold: float, early_steps: int) -> None:
        self.threshold, self.early_steps = threshold, early_steps

    def check(self, metrics, step):
        found = _first(metrics, ENTROPY_KEYS)
        if found is None or step > self.early_steps or found[1] >= self.threshold:
            return None
        return (found[0], found[1], f"{found[0]} = {found[1]:.4g} below {self.threshold:g} at step "
                f"{step}, early in training (first {self.early_steps} steps): premature collapse")


class ModelVsReturnRule(Rule):
    """Model error falls while the return stays flat: the model learns what does not matter."""

    name = "model_vs_return"

    def __init__(self, window: int, drop: float, flat: float) -> None:
        self.drop, self.flat = drop, flat
        self.losses: deque[float] = deque(maxlen=window)
        self.returns: deque[float] = deque(maxlen=window)

    def check(self, metrics, step):
        loss = _first(metrics, ("model/one_step_loss",))
        ret = _first(metrics, ("episode/return_mean",))
        if loss is not None:
            self.losses.append(loss[1])
        if ret is not None:
            self.returns.append(ret[1])
        if (loss is None or len(self.losses) < self.losses.maxlen
                or len(self.returns) < self.returns.maxlen):
            return None
        first, last = self.losses[0], self.losses[-1]
        falling = first > 0 and (first - last) / first >= self.drop
        moved = (max(self.returns) - min(self.returns)) / (abs(self.returns[0]) + 1.0)
        if falling and moved < self.flat:
            return ("model/one_step_loss", last,
                    f"model/one_step_loss fell {100 * (first - last) / first:.0f}% ({first:.4g} -> "
                    f"{last:.4g}) while episode/return_mean stayed flat (moved {100 * moved:.1f}%)")
        return None


class PlanGapRule(Rule):
    name = "plan_gap"

    def __init__(self, gap: float, patience: int) -> None:
        self.gap, self.patience = gap, patience
        self.plan: float | None = None
        self.real: float | None = None
        self.run = 0

    def check(self, metrics, step):
        plan = _first(metrics, ("mpc/plan_value",))
        real = _first(metrics, ("mpc/realized_return",))
        if plan is None and real is None:
            return None
        self.plan = plan[1] if plan else self.plan
        self.real = real[1] if real else self.real
        if self.plan is None or self.real is None:
            return None
        rel = abs(self.plan - self.real) / (abs(self.real) + 1.0)
        self.run = self.run + 1 if rel > self.gap else 0
        if self.run >= self.patience:
            return ("mpc/plan_value", self.plan,
                    f"mpc/plan_value {self.plan:.4g} diverges from mpc/realized_return {self.real:.4g} "
                    f"(gap {rel:.2f} of |return|+1 > {self.gap:g} for {self.run} events): shorten the "
                    "horizon, add a value tail or raise the uncertainty penalty")
        return None


class NanRule(Rule):
    name = "nan"

    def check(self, metrics, step):
        bad = [k for k, v in metrics.items()
               if isinstance(v, float) and not math.isfinite(v)]
        if not bad:
            return None
        return bad[0], float(metrics[bad[0]]), f"non-finite metrics: {', '.join(sorted(bad))}"


def build_rules(cfg: AlertsConfig, total_steps: int) -> list[Rule]:
    p = cfg.alert_patience
    return [
        NanRule(),
        SpikeRule("kl_spike", KL_KEYS[:1], cfg.alert_kl_spike_factor, cfg.alert_min_history,
                  cfg.alert_kl_floor),
        EarlyEntropyRule(cfg.alert_entropy_min, int(cfg.alert_early_frac * total_steps)),
        PersistentRule(
            "clip_fraction", ("ppo/clip_fraction",),
            lambda v: v < cfg.alert_clip_low or v > cfg.alert_clip_high,
            lambda k, v, n: (f"{k} = {v:.3g} near {'0 (steps too timid)' if v < 0.5 else '1 (over-stepping)'}"
                             f" for {n} updates (healthy 0.1-0.3)"), p),
        PersistentRule(
            "alpha_high", ("sac/alpha",), lambda v: v > cfg.alert_alpha_max,
            lambda k, v, n: f"{k} = {v:.3g} above {cfg.alert_alpha_max:g} for {n} updates: noisy "
                            "actions, no improvement", cfg.alert_alpha_patience),
        SpikeRule("critic_spike", CRITIC_KEYS, cfg.alert_critic_spike_factor, cfg.alert_min_history),
        ModelVsReturnRule(cfg.alert_window, cfg.alert_model_drop, cfg.alert_return_flat),
        PlanGapRule(cfg.alert_plan_gap, p),
        PersistentRule(
            "dreamer_kl", ("dreamer/kl",), lambda v: v < cfg.alert_dreamer_kl_min,
            lambda k, v, n: f"{k} = {v:.3g} below {cfg.alert_dreamer_kl_min:g} for {n} events: "
                            "posterior collapse", p),
        PersistentRule(
            "negative_ev", ("explained_variance",), lambda v: v < 0.0,
            lambda k, v, n: f"{k} = {v:.3g} negative for {n} updates: value targets inconsistent "
                            "(normalize returns, reduce gamma/lambda)", p),
    ]


class AlertsBackend:
    """A Logger backend: runs the rules on each event, raises an alert when a rule starts firing."""

    def __init__(self, rules: list[Rule], run_dir: str | None = None,
                 print_fn: Callable[[str], None] | None = None) -> None:
        self.rules = rules
        self.path = os.path.join(run_dir, "alerts.jsonl") if run_dir else None
        self._fh: Any = None  # opened at the first alert: a quiet run leaves no file
        self._print = print_fn or (lambda s: print(s, file=sys.stderr))
        self._firing: set[str] = set()
        self.alerts: list[Alert] = []

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        for rule in self.rules:
            hit = rule.check(metrics, step)
            if hit is None:
                self._firing.discard(rule.name)
                continue
            if rule.name in self._firing:
                continue  # same stretch of trouble: already reported
            self._firing.add(rule.name)
            alert = Alert(rule.name, hit[0], hit[1], step, hit[2])
            self.alerts.append(alert)
            self._print(f"ALERT [{rule.name}] step {step}: {alert.message}")
            if self.path is not None:
                if self._fh is None:
                    self._fh = open(self.path, "a", encoding="utf-8")
                self._fh.write(json.dumps(alert.to_dict(), allow_nan=True) + "\n")
                self._fh.flush()

    def replay(self, rows: list[Mapping[str, Any]]) -> None:
        """Run the rules over a resumed run's kept metrics lines, silently: the rules' running
        state and the alerts raised so far come back exactly as an unbroken run has them, and
        alerts.jsonl is rewritten to those (dropping any raised after the checkpoint)."""
        quiet, path = self._print, self.path
        self._print, self.path = (lambda line: None), None
        try:
            for row in rows:
                self.write({k: v for k, v in row.items() if k != "time/steps"},
                           int(row.get("time/steps", 0)))
        finally:
            self._print, self.path = quiet, path
        if path is not None and (self.alerts or os.path.isfile(path)):
            with open(path, "w", encoding="utf-8") as fh:
                fh.writelines(json.dumps(a.to_dict(), allow_nan=True) + "\n" for a in self.alerts)

    def summary(self) -> dict[str, Any]:
        by_rule: dict[str, int] = {}
        for a in self.alerts:
            by_rule[a.rule] = by_rule.get(a.rule, 0) + 1
        return {"alerts/count": len(self.alerts), "alerts/by_rule": by_rule}

    def close(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._fh.close()


def read_alerts(run_dir: str) -> list[dict[str, Any]]:
    path = os.path.join(run_dir, "alerts.jsonl")
    return read_jsonl(path) if os.path.isfile(path) else []
