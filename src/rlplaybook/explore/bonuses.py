"""Intrinsic rewards: counts, SimHash, pseudo-counts, ICM and RND (docs/exploration.md).

Every bonus maps a batch of transitions (s, a, s') to raw intrinsic rewards r_int(s'),
the novelty of the state arrived in, and may learn from the transitions it saw:

- count        r_int = 1 / sqrt(N(s'))                           exact visit counts
- simhash      r_int = 1 / sqrt(N(phi(s'))),  phi(s) = sign(A g(s)), A ~ N(0, 1)^{k x d}
                                                                 (Tang et al. 2017)
- pseudocount  N^(x) = rho(x) (1 - rho'(x)) / (rho'(x) - rho(x)),  r_int = 1 / sqrt(N^ + eps)
               rho: a factorised Bernoulli density over binary features (KT estimator per
               bit), rho': the same after one update on x (Bellemare et al. 2016)
- icm          r_int = eta ||phi(s') - f(phi(s), a)||^2; features phi trained by the inverse
               model g(phi(s), phi(s')) -> a, loss (1 - w) L_inv + w L_fwd (Pathak et al. 2017)
- rnd          r_int = eta ||f_p(s') - f_t(s')||^2, f_t fixed and random, f_p trained to match
               it on normalised observations (Burda et al. 2018)

The scale beta, the schedule, normalisation and clipping live in `explore.wrapper`.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.core.running_stats import RunningMeanStd
from rlplaybook.nets.mlp import MLP
from rlplaybook.nets.policy import ObsConverter
from rlplaybook.nets.q_networks import ObsFlattener

HASH_TABLE_SIZE = 1 << 22  # buckets for hashed counts; collisions stay rare below ~10^5 states


def _flat_obs(obs_space: spaces.Space, what: str):
    """numpy obs batch -> float32 tensor [B, d] (one-hot for Discrete, Dict keys joined)."""
    try:
        flatten = ObsFlattener(obs_space)
    except (EnvError, ValueError):
        raise EnvError(f"bonus={what} needs vector observations (Box, Discrete, MultiBinary or a "
                       f"Dict of those), got {obs_space}") from None
    convert = ObsConverter(obs_space)

    def features(obs) -> torch.Tensor:
        x = flatten(convert(obs)).float()
        return x.reshape(x.shape[0], -1)

    return features, flatten.out_dim


class Bonus:
    """Interface: `reward` (raw r_int of a batch; it also records the visit, and learned bonuses
    train on their own schedule), `metrics` (training losses since the last call),
    `state_dict` for checkpoints."""

    learns = False

    def reward(self, obs, action, next_obs) -> np.ndarray:
        raise NotImplementedError

    def metrics(self) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


# ---- counts -------------------------------------------------------------------------------
def _bucket(h: np.ndarray) -> np.ndarray:
    """int64 hashes -> table slots. A shift-multiply finaliser first: float bit patterns
    have zero low bits, so a plain modulo by a power of two would send them all to slot 0."""
    h = h ^ (h >> 31)
    h = h * np.int64(0x5851F42D4C957F2D)  # wraps mod 2^64, as intended
    return (h ^ (h >> 29)) % HASH_TABLE_SIZE


class CountBonus(Bonus):
    """r_int = 1/sqrt(N(s')) with N counted after the visit. Discrete obs index a table
    directly; other discrete-valued obs (one-hot Boxes, MultiBinary, grids) are keyed by an
    exact hash of their values into a bucket table. A continuous Box visits a new float
    vector almost every step, so exact counts make r_int a constant 1: `bins` > 0 counts
    cells of a grid with `bins` per dimension over the space's bounds instead, and without it
    the bonus warns once it sees that nearly every state is new."""

    WARN_AFTER = 2_000  # visits before judging whether exact counting can work here

    def __init__(self, obs_space: spaces.Space, seed: int, bins: int = 0) -> None:
        self.visits = self.first_visits = 0
        self.warned = bins > 0
        if isinstance(obs_space, spaces.Discrete):
            self.direct, self.start = True, int(obs_space.start)
            self.counts = np.zeros(int(obs_space.n), dtype=np.int64)
            self.warned = True
            return
        self.direct = False
        features, dim = _flat_obs(obs_space, "count")
        flat_box = isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1
        # the per-step path: a flat Box needs no torch round trip
        self.values = ((lambda obs: np.asarray(obs, dtype=np.float32)) if flat_box
                       else (lambda obs: features(obs).numpy()))
        if bins > 0:
            if not flat_box or not np.isfinite(obs_space.low).all() or not np.isfinite(obs_space.high).all():
                raise ConfigError(f"count_bins={bins} needs a flat Box observation with finite bounds, "
                                  f"got {obs_space}; use bonus=simhash for it")
            low = obs_space.low.astype(np.float64)
            width = np.where(obs_space.high > obs_space.low, obs_space.high - obs_space.low, 1.0)
            raw = self.values

            def cells(obs) -> np.ndarray:  # grid cell indices: counted exactly, as wanted
                index = ((raw(obs) - low) / width * bins).astype(np.int64)
                return np.clip(index, 0, bins - 1).astype(np.float32)

            self.values = cells
        # exact float32 bit patterns -> int64 key by random odd multipliers (a linear hash;
        # distinct observations collide only through the modulo)
        self.multipliers = np.random.default_rng(seed).integers(1, 2**62, size=dim) | 1
        self.counts = np.zeros(HASH_TABLE_SIZE, dtype=np.int64)

    def keys(self, obs) -> np.ndarray:
        if self.direct:
            return np.asarray(obs, dtype=np.int64).reshape(-1) - self.start
        bits = np.ascontiguousarray(self.values(obs), dtype=np.float32).view(np.int32)
        return _bucket((bits * self.multipliers).sum(axis=1))

    def reward(self, obs, action, next_obs) -> np.ndarray:
        keys = self.keys(next_obs)
        np.add.at(self.counts, keys, 1)
        n = self.counts[keys]
        if not self.warned:
            self._judge(int((n == 1).sum()), len(n))
        return 1.0 / np.sqrt(n)

    def _judge(self, new: int, visits: int) -> None:
        self.first_visits += new
        self.visits += visits
        if self.visits >= self.WARN_AFTER:
            self.warned = True
            if self.first_visits >= 0.95 * self.visits:
                print(f"rlplaybook: warning: bonus=count: {self.first_visits} of the first {self.visits} "
                      "visited states were new, so r_int = 1/sqrt(N) is nearly constant (continuous "
                      "observations are counted as exact float vectors); set count_bins=N to count "
                      "grid cells, or use bonus=simhash or rnd", file=sys.stderr, flush=True)

    def state_dict(self) -> dict[str, Any]:
        used = np.flatnonzero(self.counts)  # the table is mostly empty: store what is used
        return {"slots": used, "counts": self.counts[used]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.counts[:] = 0
        self.counts[np.asarray(state["slots"], dtype=np.int64)] = np.asarray(state["counts"])


class SimHashBonus(CountBonus):
    """Counts of the k-bit code sign(A g(s) + b) (A Gaussian, fixed; b = 0 but for bounded
    continuous boxes): nearby continuous states share a bucket, so counting generalises;
    more bits = finer buckets (Tang et al. 2017)."""

    def __init__(self, obs_space: spaces.Space, seed: int, bits: int) -> None:
        self.direct, self.warned = False, True  # similar states share codes by design
        self.features, dim = _flat_obs(obs_space, "simhash")
        rng = np.random.default_rng(seed)
        self.projection = rng.standard_normal((dim, bits)).astype(np.float32)
        self.offset = np.zeros(bits, np.float32)
        # A continuous Box with finite bounds (MountainCar: position spans 1.8, velocity 0.14)
        # is first scaled by its range, and each hyperplane gets a random offset:
        # through the origin, sign(A x) of a 2-D state would depend only on its angle, so the
        # buckets would be thin slices, not cells. One-hot and [0, 1] boxes and unbounded
        # boxes are hashed as they are (their features are already comparable).
        if isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1:
            low, high = obs_space.low.astype(np.float64), obs_space.high.astype(np.float64)
            unit = np.all((low == 0) & (high == 1))
            if np.isfinite(low).all() and np.isfinite(high).all() and not unit:
                width = np.where(high > low, high - low, 1.0)
                self.projection /= width.astype(np.float32)[:, None]
                # hyperplane k passes through a uniform random point p_k of the box
                points = low + (high - low) * rng.random((bits, dim))
                self.offset = -np.einsum("kd,dk->k", points, self.projection).astype(np.float32)
        self.multipliers = rng.integers(1, 2**62, size=bits) | 1
        self.counts = np.zeros(HASH_TABLE_SIZE, dtype=np.int64)

    def codes(self, obs) -> np.ndarray:
        """[B, k] bits of sign(A g(s))."""
        return self.features(obs).numpy() @ self.projection + self.offset > 0

    def keys(self, obs) -> np.ndarray:
        return _bucket((self.codes(obs) * self.multipliers).sum(axis=1))


# ---- pseudo-counts ------------------------------------------------------------------------
def pseudo_count(log_rho: np.ndarray, log_rho_next: np.ndarray) -> np.ndarray:
    """N^(x) = rho (1 - rho') / (rho' - rho), from log-densities before and after one update
    on x (Bellemare et al. 2016). Written as (1 - rho') / (rho'/rho - 1) so tiny densities stay exact;
    a model that did not gain density on x (rho' <= rho) gets N^ = inf (no bonus)."""
    gain = np.expm1(log_rho_next - log_rho)  # rho'/rho - 1
    with np.errstate(divide="ignore", invalid="ignore"):
        n = -np.expm1(log_rho_next) / gain
    return np.where(gain > 0, np.maximum(n, 0.0), np.inf)


class BernoulliDensity:
    """rho(x) = prod_i p_i(x_i) over binary features, p_i(1) = (n_i + 1/2) / (n + 1) (the
    Krichevsky-Trofimov estimator): a density model whose one-step update is exact."""

    def __init__(self, dim: int) -> None:
        self.ones = np.zeros(dim, dtype=np.float64)
        self.n = 0.0

    def log_prob(self, bits: np.ndarray, extra: float = 0.0) -> np.ndarray:
        """log rho(x) for a batch [B, dim]; `extra`=1 gives rho' (after one update on each x)."""
        p1 = (self.ones + 0.5 + extra * bits) / (self.n + 1.0 + extra)
        return np.where(bits, np.log(p1), np.log1p(-p1)).sum(axis=1)

    def update(self, bits: np.ndarray) -> None:
        self.ones += bits.sum(axis=0)
        self.n += len(bits)


class PseudoCountBonus(Bonus):
    """r_int = 1/sqrt(N^(x) + eps) with N^ from `BernoulliDensity` over binary features of
    the observation: one-hot bits for Discrete, the values themselves for [0, 1] Boxes and
    MultiBinary, SimHash bits otherwise."""

    def __init__(self, obs_space: spaces.Space, seed: int, bits: int, eps: float) -> None:
        self.eps = eps
        features, dim = _flat_obs(obs_space, "pseudocount")
        unit_box = (isinstance(obs_space, spaces.Box) and obs_space.low.min() >= 0
                    and obs_space.high.max() <= 1)
        if isinstance(obs_space, (spaces.Discrete, spaces.MultiBinary)) or unit_box:
            self.binary = lambda obs: features(obs).numpy() > 0.5
        else:
            hasher = SimHashBonus(obs_space, seed, bits)
            self.binary, dim = hasher.codes, bits
        self.density = BernoulliDensity(dim)

    def reward(self, obs, action, next_obs) -> np.ndarray:
        bits = self.binary(next_obs)
        n_hat = pseudo_count(self.density.log_prob(bits), self.density.log_prob(bits, extra=1.0))
        self.density.update(bits)
        return 1.0 / np.sqrt(n_hat + self.eps)

    def state_dict(self) -> dict[str, Any]:
        return {"ones": self.density.ones.copy(), "n": self.density.n}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.density.ones[:] = np.asarray(state["ones"])
        self.density.n = float(state["n"])


# ---- learned bonuses ----------------------------------------------------------------------
class _LearnedBonus(Bonus):
    """A bonus with networks (`self.nets`) trained on its own schedule: each batch it rates is
    kept in a FIFO ring of features (refreshing, so the model follows the current visit
    distribution instead of overfitting an old one), and every `train_every` env steps it takes
    `gradient_steps` Adam steps on random minibatches of the ring."""

    learns = True
    uses_obs = True  # False: rates s' alone (the ring's x column then repeats x_next)

    def setup(self, nets: dict[str, torch.nn.Module], obs_dim: int, action_dim: int, schedule: Any,
              seed: int) -> None:
        self.nets = torch.nn.ModuleDict(nets)
        self.optimizer = torch.optim.Adam([p for p in self.nets.parameters() if p.requires_grad],
                                          lr=schedule.bonus_lr)
        self.capacity, self.batch_size = schedule.bonus_buffer_size, schedule.bonus_batch_size
        self.train_every, self.gradient_steps = schedule.bonus_train_every, schedule.bonus_gradient_steps
        self.ring_x = torch.zeros(self.capacity, obs_dim)
        self.ring_a = torch.zeros(self.capacity, action_dim)
        self.ring_next = torch.zeros(self.capacity, obs_dim)
        self.size = self.pos = self.since_train = 0
        self.rng = np.random.default_rng(seed)
        self.stats: list[dict[str, torch.Tensor]] = []

    def encode_action(self, action, n: int) -> torch.Tensor:
        return torch.zeros(n, 0)  # bonuses of the state alone store no action

    def reward(self, obs, action, next_obs) -> np.ndarray:
        x_next = self.features(next_obs)
        x = self.features(obs) if self.uses_obs else x_next
        a = self.encode_action(action, len(x_next))
        with torch.no_grad():
            r = self.rate(x, a, x_next).double().numpy()
        self.remember(x, a, x_next)
        return r

    def remember(self, x: torch.Tensor, a: torch.Tensor, x_next: torch.Tensor) -> None:
        n = len(x)
        first = min(n, self.capacity - self.pos)  # slices, not index scatter: this runs per step
        for ring, values in ((self.ring_x, x), (self.ring_a, a), (self.ring_next, x_next)):
            ring[self.pos:self.pos + first] = values[:first]
            ring[:n - first] = values[first:]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        self.since_train += len(x)
        if self.since_train >= self.train_every:
            self.since_train = 0
            n = min(self.batch_size, self.size)
            for _ in range(self.gradient_steps):
                batch = torch.from_numpy(self.rng.integers(0, self.size, size=n))
                self.stats.append(self.train(self.ring_x[batch], self.ring_a[batch], self.ring_next[batch]))

    def rate(self, x, a, x_next) -> torch.Tensor:
        raise NotImplementedError

    def train(self, x, a, x_next) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def metrics(self) -> dict[str, float]:
        """Mean training losses since the last call."""
        if not self.stats:
            return {}
        out = {k: float(torch.stack([s[k] for s in self.stats]).mean()) for k in self.stats[0]}
        self.stats = []
        return out

    def step(self, loss: torch.Tensor) -> None:
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(), "optimizer": self.optimizer.state_dict(),
                "rng": self.rng.bit_generator.state, "since_train": self.since_train}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.since_train = int(state["since_train"])  # the ring restarts empty, like replay


class ICMBonus(_LearnedBonus):
    """Intrinsic Curiosity Module: features phi, inverse model g, forward model f."""

    def __init__(self, obs_space, action_space, config: Any, seed: int) -> None:
        self.features, obs_dim = _flat_obs(obs_space, "icm")
        if isinstance(action_space, spaces.Discrete):
            self.n_actions, self.action_dim = int(action_space.n), int(action_space.n)
            self.action_start = int(action_space.start)
        elif isinstance(action_space, spaces.Box) and len(action_space.shape) == 1:
            self.n_actions, self.action_dim = None, int(action_space.shape[0])
        else:
            raise EnvError(f"bonus=icm needs a Discrete or 1-D Box action space, got {action_space}")
        c = config
        self.eta, self.forward_weight = c.curiosity_eta, c.icm_forward_weight
        hidden, dim = c.bonus_hidden_sizes, c.icm_feature_dim
        with torch.random.fork_rng(devices=[]):  # the agent's own randomness must not depend on the bonus
            torch.manual_seed(seed)
            self.phi = MLP(obs_dim, hidden, dim, activation="relu")
            self.inverse = MLP(2 * dim, hidden, self.action_dim, activation="relu")
            self.forward_model = MLP(dim + self.action_dim, hidden, dim, activation="relu")
        self.setup({"phi": self.phi, "inverse": self.inverse, "forward_model": self.forward_model},
                   obs_dim, self.action_dim, c, seed)

    def encode_action(self, action, n: int) -> torch.Tensor:
        a = torch.as_tensor(np.asarray(action))
        if self.n_actions is None:
            return a.float().reshape(len(a), -1)
        return F.one_hot(a.long().reshape(-1) - self.action_start, self.n_actions).float()

    def losses(self, x, a, x_next):
        """(forward error per sample [B], inverse loss, forward loss)."""
        phi, phi_next = self.phi(x), self.phi(x_next)
        # the forward loss must not shape phi (else phi collapses to make prediction easy)
        predicted = self.forward_model(torch.cat([phi.detach(), a], dim=1))
        forward_error = 0.5 * (predicted - phi_next.detach()).pow(2).sum(dim=1)
        logits = self.inverse(torch.cat([phi, phi_next], dim=1))
        if self.n_actions is None:
            inverse_loss = (logits - a).pow(2).sum(dim=1).mean()
        else:
            inverse_loss = F.cross_entropy(logits, a.argmax(dim=1))
        return forward_error, inverse_loss, forward_error.mean()

    def rate(self, x, a, x_next) -> torch.Tensor:
        forward_error, _, _ = self.losses(x, a, x_next)
        return self.eta * 2.0 * forward_error  # eta ||phi(s') - f(phi(s), a)||^2

    def train(self, x, a, x_next) -> dict[str, torch.Tensor]:
        _, inverse_loss, forward_loss = self.losses(x, a, x_next)
        w = self.forward_weight
        self.step((1.0 - w) * inverse_loss + w * forward_loss)
        return {"icm/inverse_loss": inverse_loss.detach(), "icm/forward_loss": forward_loss.detach()}


class RNDBonus(_LearnedBonus):
    """Random Network Distillation on observations normalised by a running mean/std (clipped
    to +-5, as Burda et al.), the statistics updated with every observed batch."""

    uses_obs = False

    def __init__(self, obs_space, config: Any, seed: int) -> None:
        self.features, obs_dim = _flat_obs(obs_space, "rnd")
        c = config
        self.eta = c.curiosity_eta
        with torch.random.fork_rng(devices=[]):  # the agent's own randomness must not depend on the bonus
            torch.manual_seed(seed)
            self.target = MLP(obs_dim, c.bonus_hidden_sizes, c.rnd_output_dim, activation="relu")
            self.predictor = MLP(obs_dim, c.bonus_hidden_sizes, c.rnd_output_dim, activation="relu",
                                 layer_norm=True)
        self.target.requires_grad_(False)
        self.obs_rms = RunningMeanStd(obs_dim)
        self.setup({"target": self.target, "predictor": self.predictor}, obs_dim, 0, c, seed)

    def normalized(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.obs_rms.normalize(x.numpy(), clip=5.0))

    def errors(self, x: torch.Tensor) -> torch.Tensor:
        """||f_p(x) - f_t(x)||^2 per sample, x raw features."""
        z = self.normalized(x)
        return (self.predictor(z) - self.target(z)).pow(2).sum(dim=1)

    def rate(self, x, a, x_next) -> torch.Tensor:
        return self.eta * self.errors(x_next)

    def remember(self, x, a, x_next) -> None:
        self.obs_rms.update(x_next.numpy())  # every observed state, not only trained-on samples
        super().remember(x, a, x_next)

    def train(self, x, a, x_next) -> dict[str, torch.Tensor]:
        loss = self.errors(x_next).mean()
        self.step(loss)
        return {"rnd/predictor_loss": loss.detach()}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "obs_rms": self.obs_rms.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.obs_rms.load_state_dict(state["obs_rms"])


def make_bonus(config: Any, obs_space: spaces.Space, action_space: spaces.Space, seed: int) -> Bonus:
    c = config
    if c.bonus == "count":
        return CountBonus(obs_space, seed, c.count_bins)
    if c.bonus == "simhash":
        return SimHashBonus(obs_space, seed, c.simhash_bits)
    if c.bonus == "pseudocount":
        return PseudoCountBonus(obs_space, seed, c.simhash_bits, c.pseudocount_eps)
    if c.bonus == "icm":
        return ICMBonus(obs_space, action_space, c, seed)
    if c.bonus == "rnd":
        return RNDBonus(obs_space, c, seed)
    raise ValueError(f"no bonus module for {c.bonus!r}")  # Literal-checked by the config
