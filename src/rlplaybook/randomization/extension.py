"""The `randomization` config section (Tobin et al. 2017; ADR from OpenAI et al.
2019; docs/shaping_curriculum.md):

    max_pi  E_{xi ~ p_t(xi)} [ sum_k gamma^k r^xi(s_k, a_k) ]

- every training env draws xi from `randomize` at each reset (`RandomizedEnv`);
- ADR (adr=true): each parameter's range is the configured one scaled by s_t about its
  nominal value (in log space for log-uniform ones), and every `adr_window` episodes
      s_{t+1} = clip(s_t (1 + adr_alpha (p_hat - adr_p_low)), 0.01, 1)
  (the seed's range_{t+1} = range_t (1 + alpha (p_hat - p_low))): ranges widen while the
  agent succeeds more often than p_low and narrow when it fails;
- worst case: a fraction `adversarial_fraction` of episodes runs the member of a small
  adversarial set S (the corners of the box, or `adversarial_set_size` random draws) with
  the lowest recent return: max_pi min_{xi in S} E[sum gamma^t r^xi];
- held-out: `randomize_heldout` ranges evaluated greedily beside every evaluation and
  logged as `eval_heldout/...`, next to `eval/...` under the training ranges.
Logged every `adr_window` episodes: `randomization/success_rate`, `randomization/return_mean`,
`randomization/range_scale`, `randomization/<name>_low|high`, `randomization/adversarial_return`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.sources import env_options
from rlplaybook.experiment.callbacks import Callback, Periodic
from rlplaybook.experiment.evaluation import eval_seed, evaluate
from rlplaybook.experiment.extensions import Extension
from rlplaybook.randomization.space import ParamRange, env_parameters, parse_space
from rlplaybook.randomization.wrappers import RandomizedEnv

HELDOUT_SEED_OFFSET = 500_000


@dataclass
class RandomizationConfig:
    randomize: dict = param(
        {}, "parameter ranges drawn at every reset: {name: [low, high] or [low, high, log]}")
    randomize_heldout: dict = param({}, "held-out ranges, evaluated as eval_heldout/ (same format)")
    adr: bool = param(False, "automatic domain randomization: widen ranges on success, narrow on failure")
    adr_alpha: float = param(0.5, "ADR step alpha in s <- s (1 + alpha (p_hat - p_low))", min=0.0, max=10.0,
                             min_exclusive=True)
    adr_p_low: float = param(0.5, "ADR success rate below which ranges shrink", min=0.0, max=1.0)
    adr_window: int = param(20, "episodes per ADR update (and per randomization/ log line)", min=1)
    adr_init_scale: float = param(0.1, "ADR starting scale s_0 of every range (1: the full range)",
                                  min=0.0, max=1.0, min_exclusive=True)
    adr_success_return: float | None = param(
        None, "an episode succeeds when its return reaches this (None: the env's info is_success)")
    adversarial_fraction: float = param(0.0, "fraction of episodes run at the worst member of the "
                                        "adversarial set", min=0.0, max=1.0)
    adversarial_set_size: int = param(8, "members of the adversarial set (corners when 2^k fit)",
                                      min=1, max=256)


def scaled_bounds(r: ParamRange, nominal: float, scale: float) -> tuple[float, float]:
    c = float(np.clip(nominal, r.low, r.high))
    if r.log:
        lc = np.log(c)
        return (float(np.exp(lc + scale * (np.log(r.low) - lc))),
                float(np.exp(lc + scale * (np.log(r.high) - lc))))
    return c + scale * (r.low - c), c + scale * (r.high - c)


def adversarial_set(ranges: list[ParamRange], size: int, seed: int) -> list[dict[str, float]]:
    if 2 ** len(ranges) <= size:
        return [dict(zip([r.name for r in ranges], corner))
                for corner in itertools.product(*[(r.low, r.high) for r in ranges])]
    rng = np.random.default_rng([seed, 0xAD5])
    return [{r.name: r.sample(rng) for r in ranges} for _ in range(size)]


class RandomizationCallback(Callback):
    state_key = "randomization"

    def __init__(self, ext: RandomizationExtension) -> None:
        self.ext, self.cfg = ext, ext.config
        self.scale = ext.config.adr_init_scale if ext.config.adr else 1.0
        self.member_returns = [[] for _ in ext.adversarial]
        self._success: list[float] = []
        self._returns: list[float] = []
        self.rows: list[dict[str, float]] = []

    def bounds(self) -> dict[str, tuple[float, float]]:
        return {r.name: scaled_bounds(r, self.ext.nominal[r.name], self.scale) for r in self.ext.ranges}

    def state_dict(self) -> dict:
        return {"scale": self.scale, "member_returns": [list(r) for r in self.member_returns],
                "window": [list(self._success), list(self._returns)]}

    def load_state_dict(self, state: dict) -> None:
        self.scale = float(state["scale"])
        self.member_returns = [list(r) for r in state["member_returns"]]
        self._success, self._returns = list(state["window"][0]), list(state["window"][1])

    def on_start(self, trainer: Any) -> None:
        if self.cfg.adr:
            trainer.envs.set_attr("randomization_bounds", self.bounds())

    def on_episodes(self, trainer: Any, done: np.ndarray, info: dict, returns: np.ndarray,
                    lengths: np.ndarray) -> None:
        final = info.get("final_info", {})
        index = np.asarray(final["randomization_index"])[done]
        if self.cfg.adr_success_return is not None:
            success = returns >= self.cfg.adr_success_return
        elif "is_success" in final:
            success = np.asarray(final["is_success"], dtype=bool)[done]
        else:  # no success signal (then adr is off): nan, so only returns are logged
            success = np.full(len(returns), np.nan)
        drawn = index < 0  # adversarial episodes say nothing about the training ranges
        self._success.extend(success[drawn].astype(float).tolist())
        self._returns.extend(returns[drawn].tolist())
        if self.member_returns:
            for i, ret in zip(index[~drawn], returns[~drawn]):
                self.member_returns[i] = (self.member_returns[i] + [float(ret)])[-5:]
            means = [np.mean(r) if r else -np.inf for r in self.member_returns]  # untried first
            trainer.envs.set_attr("randomization_worst", int(np.argmin(means)))
        if len(self._success) >= self.cfg.adr_window:
            self.fire(trainer)

    def fire(self, trainer: Any) -> None:
        p_hat = float(np.mean(self._success))  # nan without a success signal
        if self.cfg.adr:  # seed: range_{t+1} = range_t (1 + alpha (p_hat - p_low))
            self.scale = float(np.clip(self.scale * (1.0 + self.cfg.adr_alpha * (p_hat - self.cfg.adr_p_low)),
                                       0.01, 1.0))
            trainer.envs.set_attr("randomization_bounds", self.bounds())
        row = {"randomization/return_mean": float(np.mean(self._returns)),
               "randomization/range_scale": self.scale}
        if np.isfinite(p_hat):
            row["randomization/success_rate"] = p_hat
        for name, (lo, hi) in self.bounds().items():
            row[f"randomization/{name}_low"], row[f"randomization/{name}_high"] = lo, hi
        tried = [np.mean(r) for r in self.member_returns if r]
        if tried:
            row["randomization/adversarial_return"] = float(min(tried))
        self.rows.append({**row, "time/steps": trainer.steps})
        trainer.logger.log(row, trainer.steps)
        self._success.clear()
        self._returns.clear()


class HeldOutEval(Periodic):
    """Evaluation episodes (greedy or sampled, as `eval_deterministic` says) under
    `randomize_heldout` at every evaluation: `eval_heldout/...`."""

    def __init__(self, ext: RandomizationExtension, every: int) -> None:
        super().__init__(every)
        self.ext = ext
        self._done_at = -1
        self.last: dict[str, float] | None = None

    def fire(self, trainer: Any) -> None:
        t = trainer.config
        result = evaluate(trainer.agent, trainer.env_id, t.eval_episodes,
                          seed=eval_seed(t.seed) + HELDOUT_SEED_OFFSET, wrap=self.ext.heldout_wrap,
                          prefix="eval_heldout", observers=trainer.eval_observers,
                          deterministic=t.eval_deterministic, **env_options(t))
        self.last, self._done_at = result, trainer.steps
        trainer.logger.log(result, trainer.steps)

    def on_end(self, trainer: Any) -> None:
        if self._done_at != trainer.steps:
            self.fire(trainer)


class RandomizationExtension(Extension):
    key = "randomization"
    Config = RandomizationConfig

    @classmethod
    def enabled(cls, config: RandomizationConfig) -> bool:
        return bool(config.randomize or config.randomize_heldout)

    def __init__(self, config: RandomizationConfig, spec: Any) -> None:
        super().__init__(config, spec)
        from rlplaybook.envs.make import make_env

        c = config
        env = make_env(spec.env, **env_options(spec.trainer))
        try:
            allowed = env_parameters(env)
            self.nominal = {**allowed, **getattr(env.unwrapped, "params", {})}
            self.ranges = parse_space(c.randomize, allowed, "randomize", spec.env)
            self.heldout = parse_space(c.randomize_heldout, allowed, "randomize_heldout", spec.env)
            sensors = [r.name for r in self.ranges + self.heldout if r.name in ("obs_noise", "obs_bias")]
            if sensors and not (hasattr(env.observation_space, "dtype")
                                and np.issubdtype(env.observation_space.dtype, np.floating)):
                raise ConfigError(f"{sensors[0]} needs a float Box observation; env {spec.env!r} has "
                                  f"{env.observation_space}")
            _, reset_info = env.reset(seed=0)
        finally:
            env.close()
        if (c.adr or c.adversarial_fraction > 0) and not self.ranges:
            raise ConfigError("adr and adversarial_fraction need ranges in randomize "
                              "(e.g. --set 'randomize={length: [0.25, 1.0]}')")
        if c.adr and c.adr_success_return is None and "is_success" not in reset_info:
            raise ConfigError(f"adr needs a success signal: env {spec.env!r} reports no is_success, so "
                              "set adr_success_return (e.g. adr_success_return=475 on CartPole)")
        self.adversarial = adversarial_set(self.ranges, c.adversarial_set_size, spec.trainer.seed) \
            if c.adversarial_fraction > 0 else []
        self.callback = RandomizationCallback(self)

    def wrap_env(self, env: Any, index: int, training: bool) -> Any:
        if not training:
            return RandomizedEnv(env, self.ranges)
        return RandomizedEnv(env, self.ranges, self.adversarial, self.config.adversarial_fraction)

    def heldout_wrap(self, env: Any, index: int) -> Any:
        return RandomizedEnv(env, self.heldout)

    def callbacks(self) -> list[Callback]:
        out: list[Callback] = []
        if self.ranges:
            out.append(self.callback)
        if self.heldout:
            self.heldout_eval = HeldOutEval(self, self.spec.trainer.eval_every)
            out.append(self.heldout_eval)
        return out

    def summary(self) -> dict[str, Any]:
        """The final held-out evaluation beside the nominal one in summary.json."""
        held = getattr(self, "heldout_eval", None)
        return dict(held.last) if held is not None and held.last else {}
