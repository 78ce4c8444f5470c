"""Alerts: the dashboard warnings of docs/platform.md ("Alerts") as rules watching the metric
stream.

Each rule sees every Logger event (the same flat dict the files get) and says whether its
pathology is present now. An alert is raised when a rule goes from quiet to firing, so a
stretch of trouble prints one line, not one per update; the rule re-arms once the signal
recovers. Raised alerts are printed, appended to `alerts.jsonl` and counted in the run's
`summary.json`.

Rules (seed, "Recommended Dashboards" and "Diagnostics & Debugging"):

  kl_spike          KL_t > kl_spike_factor * max(kl_floor, median(KL_<t)), or KL > kl_floor
                    for `patience` updates running; kl_floor = max(alert_kl_floor,
                    2 * target_kl)                                    (PPO: too-large steps)
  entropy_collapse  while steps < early_frac * T (premature collapse):
                    discrete policy  H_t < entropy_min
                    Gaussian policy  (H_0 - H_t) / d > entropy_drop (nats per action dim),
                                     H_0 = max(first value, entropy at init); or the
                                     entropy-equivalent std exp(H_t/d - 1/2 log 2 pi e)
                                     < entropy_std_frac * action range
  clip_fraction     f_clip < clip_low or > clip_high, `patience` updates running; near 0 is not
                    judged in the first clip_warmup updates nor once the learning rate has been
                    annealed below clip_lr_frac of its first value, nor while
                    episode/return_mean climbs (> return_flat) since the small steps began
  alpha_high        SAC alpha > alpha_max for `alpha_patience` logged updates running
  critic_spike      critic loss > critic_spike_factor * median(earlier losses) and
                    sqrt(loss) > critic_rel * (|Q| + 1), Q the logged mean estimate
  model_vs_return   model/one_step_loss fell by model_drop over `window` events while
                    episode/return_mean moved less than return_flat (relative)
  plan_gap          |plan_value - realized_return| / (|realized_return| + 1) > plan_gap,
                    `patience` events running
  dreamer_kl        dreamer/kl < dreamer_kl_min for `patience` events running (posterior collapse)
  negative_ev       explained_variance, pooled over the updates of the last ev_samples env
                    steps, < ev_floor for `patience` judged updates running; an update is judged
                    after the first ev_warmup updates (and ev_warmup pools of env steps) and
                    when Var[value targets] >= ev_var_frac * its peak so far (EV of
                    near-constant targets is noise)
  nan               any metric is NaN or infinite

Why the three re-derived rules look the way they do: on healthy PPO CartPole runs (the
shipped preset, greedy return 500) the old absolute rules raised 13-15 alerts a run: EV
went negative once the returns became near-constant (every episode reaching the 500-step
limit: Var[targets] ~1e-6 against a peak ~200), per-update KL of 0.02-0.05 routinely
doubled its median, and a Gaussian policy's differential entropy is below 0.05 from the
start when log_std_init is negative (Hopper's preset: -2).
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
# the value estimate beside each critic loss: the scale its TD errors are judged against
CRITIC_Q_KEYS = {"sac/critic1_loss": "sac/q_mean", "sac/critic2_loss": "sac/q_mean",
                 "td3/critic1_loss": "td3/q_mean", "td3/critic2_loss": "td3/q_mean",
                 "dqn/loss": "dqn/q_mean"}


@dataclass
class AlertsConfig:
    alerts: bool = param(True, "watch the metrics for known training pathologies (docs/platform.md; "
                               "alerts.jsonl)")
    alert_kl_spike_factor: float = param(2.0, "KL spike: KL above this times the larger of its "
                                         "running median and alert_kl_floor", min=1.0)
    alert_kl_floor: float = param(0.1, "KL below this never alerts: twice the loosest target_kl in "
                                  "common use (0.01-0.05); a run's own target_kl raises it to "
                                  "2 * target_kl", min=0.0)
    alert_print: bool = param(True, "print each alert as it is raised (sweeps turn it off)")
    alert_entropy_min: float = param(0.05, "entropy collapse of a discrete policy: entropy below "
                                     "this (nats) early on")
    alert_entropy_drop: float = param(2.3, "entropy collapse of a Gaussian policy: entropy fell by "
                                      "more than this many nats per action dimension below its "
                                      "initial value early on (2.3 = log 10: the std shrank 10x)",
                                      min=0.0)
    alert_entropy_std_frac: float = param(0.01, "entropy collapse of a Gaussian policy: its "
                                          "entropy-equivalent std below this fraction of the "
                                          "action range early on (0: off)", min=0.0)
    alert_early_frac: float = param(0.25, "'early' = the first this fraction of total_steps",
                                    min=0.0, max=1.0)
    alert_ev_warmup: int = param(10, "negative EV: updates ignored at the start (the critic "
                                 "begins from random weights and chases moving targets)", min=0)
    alert_ev_samples: int = param(1024, "negative EV: judged on the EV pooled over the latest "
                                  "updates spanning at least this many env steps (one small "
                                  "A2C batch's EV is noise)", min=1)
    alert_ev_floor: float = param(-0.02, "negative EV: the pooled EV must fall below this (a baseline "
                                  "that is nearly constant reads EV 0 +- 0.02: REINFORCE's)", max=0.0)
    alert_ev_var_frac: float = param(0.01, "negative EV: ignored while the value targets' variance "
                                     "is below this fraction of its peak so far (EV of "
                                     "near-constant targets is noise)", min=0.0, max=1.0)
    alert_clip_low: float = param(0.001, "clip fraction counts as near 0 below this", min=0.0, max=1.0)
    alert_clip_high: float = param(0.9, "clip fraction counts as near 1 above this", min=0.0, max=1.0)
    alert_clip_samples: int = param(1024, "clip fraction: judged on the fraction pooled over the latest "
                                    "updates spanning at least this many env steps (an 8-sample "
                                    "minibatch clips 0 or 1/8 by chance)", min=1)
    alert_clip_warmup: int = param(10, "clip fraction near 0: the first updates are not judged (a fresh "
                                   "policy's first steps clip little)", min=0)
    alert_clip_lr_frac: float = param(0.5, "clip fraction near 0: not judged once the learning rate has "
                                      "been annealed below this fraction of its first value (small "
                                      "steps by design)", min=0.0, max=1.0)
    alert_alpha_max: float = param(1.0, "SAC temperature alpha above this for long", min=0.0)
    alert_alpha_patience: int = param(3, "logged updates running alpha must stay high to count as "
                                      "'long' (SAC logs every log_every env steps: 3 x 1,000 by default)",
                                      min=1)
    alert_critic_spike_factor: float = param(10.0, "critic loss above this times its running median",
                                             min=1.0)
    alert_critic_rel: float = param(0.1, "critic spike: only when sqrt(loss) is also above this "
                                    "fraction of |Q| + 1 (the value scale the critic predicts)",
                                    min=0.0)
    alert_model_drop: float = param(0.3, "model error counts as falling when it drops by this fraction",
                                    min=0.0, max=1.0)
    alert_return_flat: float = param(0.05, "return counts as flat when it moves less than this "
                                     "(relative to |return| + 1; model_vs_return, clip fraction "
                                     "near 0)", min=0.0)
    alert_plan_gap: float = param(0.5, "plan value vs realized return: relative gap that alerts",
                                  min=0.0)
    alert_dreamer_kl_min: float = param(1e-3, "Dreamer KL below this counts as collapsed", min=0.0)
    alert_patience: int = param(3, "events a persistent condition must last before it alerts", min=1)
    alert_window: int = param(10, "events in the model-error / return trend window", min=2)
    alert_min_history: int = param(5, "earlier critic losses needed before critic_spike judges", min=1)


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
    """`check(metrics, step)` -> (key, value, message) while the pathology is present, else None.
    `keys`: the metrics the rule reads (None: any); an event with none of them (an evaluation
    line between two updates) is not shown to the rule and leaves its alert state alone."""

    name = "rule"
    keys: tuple[str, ...] | None = None

    def check(self, metrics: Mapping[str, Any], step: int) -> tuple[str, float, str] | None:
        raise NotImplementedError


def _first(metrics: Mapping[str, Any], keys: tuple[str, ...]) -> tuple[str, float] | None:
    for key in keys:
        value = metrics.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return key, float(value)
    return None


class CriticSpikeRule(Rule):
    """A critic loss above `factor` x the running median of its earlier values, and large
    against the values the critic predicts: sqrt(loss), about the RMS TD error of a squared
    (or Huber) loss, above `rel` x (|Q| + 1) with Q the logged mean estimate. The second test
    is what keeps healthy discovery quiet: a -1-per-step task (MountainCar, Acrobot) has
    near-consistent targets and a loss ~1e-4 until the first goal is reached, when it jumps
    1,000x to ~0.1 against Q ~ -45 (TD errors of 1% of the value); a diverging critic is off
    by a sizeable part of what it predicts. Without a logged Q only the median test applies."""

    name = "critic_spike"

    def __init__(self, keys: tuple[str, ...], q_keys: Mapping[str, str], factor: float, rel: float,
                 min_history: int, history: int = 200) -> None:
        self.keys, self.q_keys, self.factor, self.rel = keys, q_keys, factor, rel
        self.min_history = min_history
        self.history: dict[str, deque[float]] = {k: deque(maxlen=history) for k in keys}

    def check(self, metrics, step):
        hit = None
        for key in self.keys:
            found = _first(metrics, (key,))
            if found is None:
                continue
            loss, past = found[1], self.history[key]
            if len(past) >= self.min_history and hit is None:
                median = float(np.median(past))
                q = _first(metrics, (self.q_keys[key],)) if key in self.q_keys else None
                scale = None if q is None else self.rel * (abs(q[1]) + 1.0)
                large = scale is None or math.sqrt(max(loss, 0.0)) > scale
                if median > 0 and loss > self.factor * median and large:
                    against = "" if q is None else (f"; sqrt(loss) {math.sqrt(loss):.3g} > {self.rel:g} x "
                                                    f"(|{self.q_keys[key]}| + 1) = {scale:.3g}")
                    hit = (key, loss, f"{key} = {loss:.4g} is {loss / median:.1f}x its running median "
                           f"{median:.4g} (threshold {self.factor:g}x){against}")
            past.append(loss)
        return hit


class PersistentRule(Rule):
    """`bad(value)` true for `patience` consecutive events of the key. Once firing it stays
    firing until the value has been fine for `patience` events running, so a signal that
    flickers across its threshold (a clip fraction of 0 with a blip every few updates) is one
    stretch of trouble, not an alert per flicker."""

    def __init__(self, name: str, keys: tuple[str, ...], bad: Callable[[float], bool],
                 describe: Callable[[str, float, int], str], patience: int) -> None:
        self.name, self.keys, self.bad, self.describe, self.patience = name, keys, bad, describe, patience
        self.run = self.fine = 0
        self.firing = False

    def check(self, metrics, step):
        found = _first(metrics, self.keys)
        return None if found is None else self.judge(*found)

    def judge(self, key: str, value: float):
        bad = self.bad(value)
        self.run, self.fine = (self.run + 1, 0) if bad else (0, self.fine + 1)
        if self.run >= self.patience:
            self.firing = True
        elif self.fine >= self.patience:
            self.firing = False
        if self.firing:
            return key, value, self.describe(key, value, max(self.run, 1))
        return None


class StepPool:
    """A per-update metric averaged over the latest updates that span at least `samples` env
    steps, each weighted by the env steps it covers: a small update's value is noise (an A2C
    batch's EV from 40 transitions, the clip fraction of an 8-sample minibatch), a pool of
    ~1,000 steps is not. An update that already spans `samples` is its own pool."""

    def __init__(self, samples: int) -> None:
        self.samples = samples
        self.items: deque[tuple[int, float]] = deque()  # (env steps covered, value)
        self.last_step = 0

    def add(self, value: float, step: int) -> float:
        """Pool `value`, logged at env step `step`; returns the pooled mean."""
        self.items.append((max(1, step - self.last_step), value))
        self.last_step = step
        while len(self.items) > 1 and self.steps - self.items[0][0] >= self.samples:
            self.items.popleft()
        return sum(n * v for n, v in self.items) / self.steps

    @property
    def steps(self) -> int:
        return sum(n for n, _ in self.items)

    def describe(self) -> str:
        return "" if len(self.items) == 1 else f" (pooled over the last {self.steps} env steps)"


class ClipFractionRule(PersistentRule):
    """PPO's clip fraction near 0 (steps too timid) or near 1 (over-stepping), `patience`
    updates running, the fraction pooled over `samples` env steps (StepPool). Small steps are
    trouble only when they get nowhere, so near 0 is not judged in the first `warmup` updates
    or before the pool is full, once a schedule has annealed the learning rate
    (`optim/lr_policy`) below `lr_frac` of its first value (small steps by design), nor while
    `episode/return_mean` has risen by more than `flat` (relative to |R| + 1) since the stretch
    of small steps began. RL-Zoo's PPO Acrobot-v1 settings clip nothing in their first 14
    updates, while every episode still ends at the 500-step limit and then while the return
    climbs, ~0.5% of samples after that, and nothing in their last updates as lr goes to 0."""

    def __init__(self, low: float, high: float, patience: int, warmup: int, lr_frac: float,
                 flat: float, samples: int = 1) -> None:
        super().__init__("clip_fraction", ("ppo/clip_fraction",), self.bad_value, self.message, patience)
        self.low, self.high, self.warmup, self.lr_frac, self.flat = low, high, warmup, lr_frac, flat
        self.pool = StepPool(samples)
        self.updates = 0
        self.first_lr: float | None = None
        self.stretch_return: float | None = None  # episode/return_mean when the small steps began
        self.judge_low = False

    def bad_value(self, v: float) -> bool:
        return v > self.high or (self.judge_low and v < self.low)

    def check(self, metrics, step):
        if _first(metrics, self.keys) is None:
            return None
        self.updates += 1
        fraction = self.pool.add(metrics["ppo/clip_fraction"], step)
        lr = _first(metrics, ("optim/lr_policy",))
        if lr is not None and self.first_lr is None:
            self.first_lr = lr[1]
        annealed = lr is not None and self.first_lr is not None and lr[1] < self.lr_frac * self.first_lr
        full = self.pool.steps >= self.pool.samples
        small = fraction < self.low and self.updates > self.warmup and full and not annealed
        ret = _first(metrics, ("episode/return_mean",))
        if not small:
            self.stretch_return = None
        elif self.stretch_return is None and ret is not None:
            self.stretch_return = ret[1]
        rising = (ret is not None and self.stretch_return is not None
                  and ret[1] - self.stretch_return > self.flat * (abs(self.stretch_return) + 1.0))
        self.judge_low = small and not rising
        return self.judge("ppo/clip_fraction", fraction)

    def message(self, k: str, v: float, n: int) -> str:
        near = "0 (steps too timid)" if v < 0.5 else "1 (over-stepping)"
        return f"{k} = {v:.3g}{self.pool.describe()} near {near} for {n} updates (healthy 0.1-0.3)"


# differential entropy of N(0, 1) in one dimension: H = 1/2 log(2 pi e) + log std
GAUSS_ENTROPY_0 = 0.5 * math.log(2.0 * math.pi * math.e)
TARGET_VAR_KEYS = ("value/target_var",)  # Var[value targets], where an algorithm logs it


@dataclass
class PolicyInfo:
    """What the entropy rule knows about the action distribution (unknown: kind=None)."""

    kind: str | None = None  # "discrete" | "gaussian" | None
    dims: int = 1  # action dimensions a Gaussian's entropy is summed over
    action_range: float | None = None  # geometric mean of a finite Box's (high - low)
    initial_entropy: float | None = None  # a Gaussian's entropy at initialisation, when known


def policy_info(action_space: Any, agent_config: Any = None) -> PolicyInfo:
    """PolicyInfo of a gymnasium action space; `agent_config` (an on-policy algorithm's
    config) gives an unsquashed Gaussian's entropy at initialisation from log_std_init."""
    from gymnasium import spaces

    if isinstance(action_space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        return PolicyInfo("discrete")
    if not isinstance(action_space, spaces.Box):
        return PolicyInfo()
    dims = int(np.prod(action_space.shape)) or 1
    width = np.asarray(action_space.high, dtype=np.float64) - np.asarray(action_space.low, dtype=np.float64)
    finite = bool(np.isfinite(width).all() and (width > 0).all())
    action_range = float(np.exp(np.log(width).mean())) if finite else None
    initial = None
    log_std = getattr(agent_config, "log_std_init", None)
    state_dependent = getattr(agent_config, "squash", False) or getattr(agent_config, "use_sde", False)
    if isinstance(log_std, (int, float)) and not state_dependent:
        initial = dims * (GAUSS_ENTROPY_0 + float(log_std))  # the log-std at init, every state
    return PolicyInfo("gaussian", dims, action_range, initial)


class EntropyCollapseRule(Rule):
    """Premature collapse, early in training only. A categorical entropy lies in [0, log n],
    so a near-zero absolute value means near-deterministic; a Gaussian's differential entropy
    is d (1/2 log 2 pi e + mean log std), negative for any std < 0.24, so it is judged by how
    far it fell from where it started (nats per dimension), or by an std that is a sliver of
    the action range. Unknown policy kind: only the relative drop, per 1 dimension."""

    name = "entropy_collapse"
    keys = ENTROPY_KEYS

    def __init__(self, early_steps: int, policy: PolicyInfo, entropy_min: float, drop: float,
                 std_frac: float) -> None:
        self.early_steps, self.policy = early_steps, policy
        self.entropy_min, self.drop, self.std_frac = entropy_min, drop, std_frac
        self.first: float | None = None

    def check(self, metrics, step):
        found = _first(metrics, ENTROPY_KEYS)
        if found is None:
            return None
        key, h = found
        first_event = self.first is None
        if first_event:
            self.first = h
        if step > self.early_steps and not first_event:  # a first update is early in any run
            return None
        early = (f"at step {step}, early in training (first {self.early_steps} steps): premature collapse"
                 if step <= self.early_steps else f"at step {step}, the first update: premature collapse")
        if self.policy.kind == "discrete":
            if h < self.entropy_min:
                return key, h, f"{key} = {h:.4g} below {self.entropy_min:g} nats {early}"
            return None
        d = self.policy.dims
        start = self.first if self.policy.initial_entropy is None else max(self.first,
                                                                          self.policy.initial_entropy)
        fell = (start - h) / d
        if fell > self.drop:
            return key, h, (f"{key} = {h:.4g} fell {fell:.3g} nats per action dimension from "
                            f"{start:.4g} (> {self.drop:g}: the policy std shrank "
                            f"{math.exp(fell):.3g}x) {early}")
        if self.policy.kind == "gaussian" and self.policy.action_range and self.std_frac > 0:
            std = math.exp(h / d - GAUSS_ENTROPY_0)
            if std < self.std_frac * self.policy.action_range:
                return key, h, (f"{key} = {h:.4g}: the policy std ({std:.3g}, from the entropy) is "
                                f"{100 * std / self.policy.action_range:.2g}% of the action range "
                                f"{self.policy.action_range:.3g} (< {100 * self.std_frac:g}%) {early}")
        return None


class KLSpikeRule(Rule):
    """PPO over-stepping: KL above `factor` x max(floor, running median of earlier KLs), or
    above the floor `patience` updates running. The floor keeps a quiet run's tiny, noisy KLs
    (median 0.005, routinely doubling) from counting, and makes a first update's KL of 8 nats
    alert without any history; the median keeps an already-loud run from alerting every update."""

    name = "kl_spike"
    keys = KL_KEYS[:1]

    def __init__(self, floor: float, factor: float, patience: int, history: int = 200) -> None:
        self.floor, self.factor, self.patience = floor, factor, patience
        self.history: deque[float] = deque(maxlen=history)
        self.run = 0
        self.firing = False  # a stretch of trouble lasts while the KL stays above the floor

    def check(self, metrics, step):
        found = _first(metrics, KL_KEYS[:1])
        if found is None:
            return None
        key, kl = found
        self.run = self.run + 1 if kl > self.floor else 0
        median = float(np.median(self.history)) if self.history else 0.0
        reference = max(self.floor, median)
        hit = None
        if kl > self.factor * reference:
            against = (f"its running median {median:.4g}" if median > self.floor
                       else f"the floor {self.floor:g}")
            hit = (key, kl, f"{key} = {kl:.4g} is {kl / reference:.1f}x {against} (threshold "
                   f"{self.factor:g}x): too large a step (lower lr, epochs or clip_eps; set target_kl)")
        elif self.run >= self.patience or (self.run and self.firing):
            hit = (key, kl, f"{key} = {kl:.4g} above the floor {self.floor:g} for {self.run} "
                   "updates running: steps too large (lower lr, epochs or clip_eps; set target_kl)")
        self.firing = hit is not None
        self.history.append(kl)
        return hit


def target_variance(metrics: Mapping[str, Any], ev: float) -> float | None:
    """Var[value targets] of the update: logged (`value/target_var`), or recovered from the
    on-policy rollout statistics: the GAE returns are R = A + V, so Var[R - V] = adv/std^2 and
    EV = 1 - Var[R - V] / Var[R] give Var[R] = adv/std^2 / (1 - EV). None when unknown."""
    logged = _first(metrics, TARGET_VAR_KEYS)
    if logged is not None:
        return logged[1]
    adv_std = _first(metrics, ("adv/std",))
    if adv_std is None or ev >= 1.0 - 1e-9:
        return None
    return adv_std[1] ** 2 / (1.0 - ev)


class NegativeEVRule(Rule):
    """The critic predicts worse than a constant (EV below `floor`, a little under 0),
    `patience` judged updates running, EV pooled over `samples` env steps (StepPool). Not
    judged: the first `warmup` updates and the first `warmup` pools' worth of env steps, and
    updates whose value targets hardly vary (below `var_frac` of the largest target variance
    seen), where EV is a ratio of two tiny numbers."""

    name = "negative_ev"
    keys = ("explained_variance",)

    def __init__(self, patience: int, warmup: int, var_frac: float, samples: int = 1,
                 floor: float = 0.0) -> None:
        self.patience, self.warmup, self.var_frac, self.samples = patience, warmup, var_frac, samples
        self.floor = floor
        self.updates = self.run = 0
        self.peak = 0.0
        self.pool = StepPool(samples)

    def check(self, metrics, step):
        found = _first(metrics, ("explained_variance",))
        if found is None:
            return None
        key, ev_update = found
        self.updates += 1
        ev = self.pool.add(ev_update, step)
        var = target_variance(metrics, ev_update)
        if var is not None:
            self.peak = max(self.peak, var)
        warm = self.updates > self.warmup and step >= self.warmup * self.samples
        judged = warm and (var is None or var >= self.var_frac * self.peak)
        self.run = self.run + 1 if judged and ev < self.floor else 0
        if self.run < self.patience:
            return None
        spread = ("value-target variance unknown" if var is None else
                  f"value-target variance {var:.4g}, {100 * var / self.peak:.3g}% of its peak")
        return key, ev, (f"{key} = {ev:.3g}{self.pool.describe()} negative for {self.run} updates "
                         f"({spread}): value targets inconsistent (normalize returns, reduce "
                         "gamma/lambda, check vf_coef)")


class ModelVsReturnRule(Rule):
    """Model error falls while the return stays flat: the model learns what does not matter."""

    name = "model_vs_return"
    keys = ("model/one_step_loss", "episode/return_mean")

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
    keys = ("mpc/plan_value", "mpc/realized_return")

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


def build_rules(cfg: AlertsConfig, total_steps: int, policy: PolicyInfo | None = None,
                target_kl: float | None = None) -> list[Rule]:
    """The rules for one run. `policy`: the action distribution (unknown: the entropy rule
    judges only a relative drop); `target_kl`: the algorithm's own, which raises the KL floor."""
    p = cfg.alert_patience
    kl_floor = max(cfg.alert_kl_floor, 2.0 * target_kl) if target_kl else cfg.alert_kl_floor
    return [
        NanRule(),
        KLSpikeRule(kl_floor, cfg.alert_kl_spike_factor, p),
        EntropyCollapseRule(int(cfg.alert_early_frac * total_steps), policy or PolicyInfo(),
                            cfg.alert_entropy_min, cfg.alert_entropy_drop, cfg.alert_entropy_std_frac),
        ClipFractionRule(cfg.alert_clip_low, cfg.alert_clip_high, p, cfg.alert_clip_warmup,
                         cfg.alert_clip_lr_frac, cfg.alert_return_flat, cfg.alert_clip_samples),
        PersistentRule(
            "alpha_high", ("sac/alpha",), lambda v: v > cfg.alert_alpha_max,
            lambda k, v, n: f"{k} = {v:.3g} above {cfg.alert_alpha_max:g} for {n} logged updates: "
                            "noisy actions, no improvement (check the reward scale)",
            cfg.alert_alpha_patience),
        CriticSpikeRule(CRITIC_KEYS, CRITIC_Q_KEYS, cfg.alert_critic_spike_factor, cfg.alert_critic_rel,
                        cfg.alert_min_history),
        ModelVsReturnRule(cfg.alert_window, cfg.alert_model_drop, cfg.alert_return_flat),
        PlanGapRule(cfg.alert_plan_gap, p),
        PersistentRule(
            "dreamer_kl", ("dreamer/kl",), lambda v: v < cfg.alert_dreamer_kl_min,
            lambda k, v, n: f"{k} = {v:.3g} below {cfg.alert_dreamer_kl_min:g} for {n} events: "
                            "posterior collapse", p),
        NegativeEVRule(p, cfg.alert_ev_warmup, cfg.alert_ev_var_frac, cfg.alert_ev_samples,
                       cfg.alert_ev_floor),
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
            if rule.keys is not None and not any(key in metrics for key in rule.keys):
                continue  # nothing this rule reads: its stretch of trouble (if any) goes on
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
