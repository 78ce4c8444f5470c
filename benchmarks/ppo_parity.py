"""PPO parity with Stable-Baselines3 2.9.2 on identical data: same initial weights, same
actions and observations, same minibatch order, then every intermediate compared.

    .venv/bin/python benchmarks/ppo_parity.py [--json benchmarks/results/ppo_parity.json]

SB3 lives in its own venv (never ours), so this runs as two processes exchanging files:

    python3 -m venv benchmarks/.venv-sb3
    benchmarks/.venv-sb3/bin/pip install torch==2.13.0 stable-baselines3==2.9.2

Per scenario (CartPole-v1, 8 envs, seed 0):

1. Build our PPO through the user's path (`run.resolve` + `run.build_agent`, the shipped
   preset plus the scenario's overrides) and save its initial weights under SB3's names
   (`ActorCritic` and SB3's `MlpPolicy` with separate 64x64 tanh trunks have the same layers
   in the same order, so the map is one to one).
2. Fixed actions (uniform, seeded) for every step of `updates` rollouts, and one minibatch
   permutation per epoch (our time-major flat index t * n_envs + e).
3. Ours, once per backend (`ppo_backend=autograd` and `fast`): a gymnasium SyncVectorEnv with
   SAME_STEP autoreset seeded like SB3's (env i: seed + i), the agent acting (its own numpy
   acting pass computes V and log pi; the sampled action is forced through the acting
   generator's exponential draws), the final observation swapped in on episode ends as
   experiment/collector.py does, `observe` + `update` as the Trainer calls them. Recorded:
   the rollout, GAE, and per minibatch the normalised advantages, ratio, V, entropy, the
   three loss terms, the gradient before and after clipping; the weights after each update.
4. SB3 (benchmarks/ppo_sb3_side.py, under benchmarks/.venv-sb3): its own `make_vec_env`,
   `collect_rollouts` and `train()`, steered only in which action is sampled and which
   permutation `RolloutBuffer.get` draws; the same records read from `train()`'s frame.
5. Compare: max |ours - SB3| per quantity, and relative to the quantity's max |SB3|.

Scenarios: `zoo` is our CartPole-v1 preset (RL-Zoo's settings: one 256-sample minibatch, 20
epochs, linear lr and clip) over 2 updates, `zoo_20_updates` the same over 20 updates;
`minibatch` uses 4 minibatches of 64, 4 epochs, an entropy bonus and a 20-step time limit so
truncations (V(s_T) bootstrap) occur; `value_clip` is `minibatch` with `clip_value=0.2`
(`clip_range_vf` in SB3), where the two libraries define the clipped value loss differently
(a named difference, expected not to match).

Writes the comparison to benchmarks/results/ppo_parity.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

HERE = os.path.dirname(os.path.abspath(__file__))
SB3_PY = os.path.join(HERE, ".venv-sb3", "bin", "python")
SB3_SIDE = os.path.join(HERE, "ppo_sb3_side.py")
N_ENVS, SEED = 8, 0
OURS_TO_SB3 = {
    "actor_encoder.trunk.0": "mlp_extractor.policy_net.0",
    "actor_encoder.trunk.2": "mlp_extractor.policy_net.2",
    "critic_encoder.trunk.0": "mlp_extractor.value_net.0",
    "critic_encoder.trunk.2": "mlp_extractor.value_net.2",
    "action_head.logits": "action_net",
    "value_head": "value_net",
}
MINIBATCH = {"batch_size": 64, "n_epochs": 4, "ent_coef": 0.01, "gamma": 0.99, "gae_lambda": 0.95,
             "lr": 3e-4, "lr_schedule": "constant", "clip_schedule": "constant"}
SCENARIOS = {
    "zoo": {"sets": {}, "max_episode_steps": None, "updates": 2, "expect_match": True},
    # the preset over 20 updates (5,120 env steps): schedules, Adam's step count and the
    # rollout hand-over between updates, far from the first one
    "zoo_20_updates": {"sets": {}, "max_episode_steps": None, "updates": 20, "expect_match": True},
    "minibatch": {"sets": MINIBATCH, "max_episode_steps": 20, "updates": 2, "expect_match": True},
    "value_clip": {"sets": {**MINIBATCH, "clip_value": 0.2}, "max_episode_steps": 20, "updates": 2,
                   "expect_match": False},
}
TOTAL_STEPS = 100_000
# relative tolerance (|ours - SB3| / max |SB3| of the quantity) for "matches to float
# tolerance": float32 arithmetic in another order (our fused Adam, numpy acting, the fast
# backend's batched matmuls) differs in the last bits, and 20 Adam epochs amplify that a little
REL_TOL = 1e-4

# Semantics that differ between the two libraries but that the scenarios above do not
# exercise (defaults off in both, or no numeric effect); named here and in the docs.
NAMED_DIFFERENCES = {
    "value_clipping": "clip_value / clip_range_vf: ours takes max((V - R)^2, (V_clip - R)^2) "
                      "(OpenAI baselines ppo2, the PPO paper's implementation); SB3 uses (V_clip - R)^2 "
                      "alone. Off by default in both; the value_clip scenario measures it.",
    "target_kl": "ours checks approx KL after each epoch against target_kl and stops; SB3 checks "
                 "each minibatch before its step against 1.5 * target_kl. Off by default in both.",
    "truncation_bootstrap": "same value, another place: SB3 adds gamma V(s_T) to the reward of a "
                            "truncated step (collect_rollouts); we keep the reward and use V(s_T) as "
                            "that step's successor value in GAE. Identical deltas (checked: rewards).",
    "non_finite_gradient": "ours skips the optimizer step on a NaN/inf gradient (optim/nan_count); "
                           "SB3 steps anyway. No effect on finite data.",
    "adam_kernel": "ours: torch.optim.Adam(fused=True) (autograd) or nets.flat.FlatAdam (fast); SB3: "
                   "the default single-tensor Adam; both eps 1e-5, betas (0.9, 0.999): rounding only.",
    "acting_pass": "ours samples with a numpy mirror of the MLP (Gumbel-max on exp draws of a numpy "
                   "Generator), SB3 with torch.distributions.Categorical: same distribution, other "
                   "random stream; V and log pi agree to rounding (checked: values, log_probs).",
    "minibatch_flattening": "ours flattens the rollout time-major (t * N + e), SB3 env-major "
                            "(e * T + t); with one permutation per epoch both are uniform shuffles "
                            "(mapped onto each other here). The fast backend takes a one-minibatch "
                            "epoch in stored order (a mean does not depend on it).",
}


class ForcedActions:
    """Stands in for the acting Generator: the numpy acting pass samples a Categorical as
    argmax p_i / E_i with E ~ Exp(1) (nets/fast_act.py), so E = 1 at the action to take and
    inf elsewhere makes it pick that action, and its log pi and V are computed as usual."""

    def __init__(self, actions: np.ndarray):
        self.actions, self.t = actions, 0

    def standard_exponential(self, shape):
        e = np.full(shape, np.inf)
        e[np.arange(shape[0]), self.actions[self.t]] = 1.0
        self.t += 1
        return e


class Permutations:
    """Stands in for the agent's minibatch Generator: the job's permutation per epoch."""

    def __init__(self, perms: np.ndarray):
        self.perms, self.i = perms.reshape(-1, perms.shape[-1]), 0

    def permutation(self, n):
        p = self.perms[self.i]
        assert len(p) == n
        self.i += 1
        return p.copy()


def build(scenario: dict, backend: str):
    """(agent, spec) through the user's path: the preset, then the scenario's overrides."""
    from rlplaybook.experiment import run

    sets = {"tensorboard": False, "progress": "off", "ppo_backend": backend, "eval_every": 0,
            **scenario["sets"]}
    if scenario["max_episode_steps"] is not None:
        sets["env_kwargs"] = {"max_episode_steps": scenario["max_episode_steps"]}
    spec = run.resolve("ppo", "CartPole-v1", sets=sets, flags={"seed": SEED, "total_steps": TOTAL_STEPS})
    return run.build_agent(spec), spec


def sb3_name(ours: str) -> str:
    module, _, kind = ours.rpartition(".")
    return f"{OURS_TO_SB3[module]}.{kind}"


def run_ours(scenario: dict, backend: str, init: dict, actions: np.ndarray, perms: np.ndarray,
             via_trainer: bool = False) -> dict:
    """One scenario on our side; returns the records (numpy) keyed like the SB3 side's.

    via_trainer: the steps come from the library's own loop (`run.make_collector` + `Trainer`,
    whatever vector env backend the run config picks) instead of this file's loop."""
    import rlplaybook.algos.ppo as ppo_mod
    import rlplaybook.algos.ppo_fast as fast_mod
    from rlplaybook.core.agent import Transition

    agent, spec = build(scenario, backend)
    assert (agent.fast_update is not None) == (backend == "fast")
    names = [n for n, _ in agent.net.named_parameters()]
    with torch.no_grad():
        for name, p in agent.net.named_parameters():
            p.copy_(torch.from_numpy(init[sb3_name(name)]))
    agent.net.act_rng = ForcedActions(actions)
    agent.rng = Permutations(perms)
    c = agent.config
    n = c.n_steps * N_ENVS
    out: dict[str, np.ndarray] = {}
    state = {"u": 0, "i": 0, "terms": None}

    def mb_index(i: int) -> np.ndarray:
        per_epoch = -(-n // c.batch_size)
        epoch, j = divmod(i, per_epoch)
        if backend == "fast" and c.batch_size >= n:  # whole rollout, stored order
            return np.arange(n)
        return perms[state["u"], epoch, j * c.batch_size:(j + 1) * c.batch_size]

    def record_loss(orig):
        def wrapped(log_ratio, advantages, value, old_value, returns, entropy, *rest):
            terms = orig(log_ratio, advantages, value, old_value, returns, entropy, *rest)
            state["terms"] = (terms, advantages, value, returns, entropy)
            return terms
        return wrapped

    originals = ppo_mod.ppo_loss, fast_mod.ppo_loss
    ppo_mod.ppo_loss = record_loss(originals[0])
    fast_mod.ppo_loss = record_loss(originals[1])

    def key() -> str:
        return f"u{state['u']}/mb{state['i']}"

    def grads(kind: str) -> None:
        for name, p in agent.net.named_parameters():
            out[f"{key()}/{kind}/{sb3_name(name)}"] = p.grad.detach().numpy().copy()

    def after_step(norm: float, dist=None) -> None:
        terms, adv, value, returns, entropy = state["terms"]
        if entropy is None and dist is not None:
            entropy = dist.entropy()
        flat = lambda t: t.detach().reshape(-1).numpy().astype(np.float64).copy()  # noqa: E731
        k = key()
        index = mb_index(state["i"])
        out[f"{k}/index"] = index
        out[f"{k}/advantages"] = flat(adv)
        out[f"{k}/ratio"] = flat(terms.log_ratio.exp())
        out[f"{k}/values"] = flat(value)
        out[f"{k}/returns"] = flat(returns)
        out[f"{k}/entropy"] = flat(entropy)
        out[f"{k}/policy_loss"] = np.float64(-terms.surrogate.detach().mean())
        out[f"{k}/value_loss"] = np.float64(terms.value_loss.detach().mean())
        out[f"{k}/entropy_loss"] = np.float64(-entropy.detach().mean())
        out[f"{k}/loss"] = np.float64(terms._replace(entropy=entropy).record().loss)
        out[f"{k}/grad_norm"] = np.float64(norm)
        grads("grad")
        state["i"] += 1

    if backend == "autograd":
        clip, step = agent.clip_gradients, agent.gradient_step

        def clip_gradients():
            grads("grad_raw")
            return clip()

        def gradient_step(loss):
            norm = step(loss)
            after_step(norm)
            return norm

        agent.clip_gradients, agent.gradient_step = clip_gradients, gradient_step
    else:
        fast = agent.fast_update
        gradient, fast_step = fast.gradient, fast.gradient_step

        def fast_gradient(*args):
            result = gradient(*args)
            grads("grad_raw")  # the flat gradient before gradient_step clips it
            return result

        def fast_gradient_step(*args):
            record, norm, dist = fast_step(*args)
            after_step(norm, dist)
            return record, norm, dist

        fast.gradient, fast.gradient_step = fast_gradient, fast_gradient_step

    learn = agent.learn

    def learn_recorded():
        b, u = agent.buffer, state["u"]
        for name in ("obs", "actions", "rewards", "terminated", "truncated", "values", "log_probs",
                     "truncation_values", "advantages", "returns"):
            out[f"u{u}/buf/{name}"] = getattr(b, name).copy()
        metrics = learn()
        out[f"u{u}/lr"] = np.float64(agent.optimizer.param_groups[0]["lr"])
        out[f"u{u}/n_minibatches"] = np.int64(state["i"])
        for name, p in agent.net.named_parameters():
            out[f"u{u}/weights/{sb3_name(name)}"] = p.detach().numpy().copy()
        state["u"], state["i"] = u + 1, 0
        return metrics

    agent.learn = learn_recorded
    if via_trainer:
        from rlplaybook.experiment import run
        from rlplaybook.experiment.trainer import Trainer

        collector = run.make_collector(spec)
        out["vector_env"] = np.array(type(collector.envs).__name__)
        steps = scenario["updates"] * c.n_steps * N_ENVS  # the agent's schedules keep TOTAL_STEPS
        try:
            Trainer(agent, collector, dataclasses.replace(spec.trainer, total_steps=steps),
                    "CartPole-v1").train()
        finally:
            collector.close()
            ppo_mod.ppo_loss, fast_mod.ppo_loss = originals
        assert state["u"] == scenario["updates"], "not every rollout was learned from"
        out["names"] = np.array(names)
        return out
    limit = scenario["max_episode_steps"]
    kwargs = {} if limit is None else {"max_episode_steps": limit}
    envs = gym.vector.SyncVectorEnv([partial(gym.make, "CartPole-v1", **kwargs)] * N_ENVS,
                                    autoreset_mode=AutoresetMode.SAME_STEP)
    obs, _ = envs.reset(seed=SEED)
    try:
        for _ in range(scenario["updates"] * c.n_steps):
            action = agent.act(obs)
            next_obs, reward, terminated, truncated, info = envs.step(action)
            done = terminated | truncated
            real_next = next_obs.copy()
            if done.any():  # experiment/collector.py's _with_final_obs
                real_next[done] = np.stack(info["final_obs"][done])
            agent.observe(Transition(obs, action, reward, real_next, terminated, truncated, info))
            agent.update()
            obs = next_obs
    finally:
        envs.close()
        ppo_mod.ppo_loss, fast_mod.ppo_loss = originals
    assert state["u"] == scenario["updates"], "not every rollout was learned from"
    out["names"] = np.array(names)
    return out


def run_sb3(scenario: dict, config: dict, init: dict, actions, perms, tmp: str) -> dict:
    job = {"config": config, "n_envs": N_ENVS, "seed": SEED, "updates": scenario["updates"],
           "max_episode_steps": scenario["max_episode_steps"], "total_steps": TOTAL_STEPS,
           "sb3_names": list(init)}
    paths = [os.path.join(tmp, f) for f in ("job.json", "job.npz", "sb3.npz")]
    with open(paths[0], "w") as fh:
        json.dump(job, fh)
    np.savez(paths[1], actions=actions, perms=perms, **{f"init/{k}": v for k, v in init.items()})
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    subprocess.run([SB3_PY, SB3_SIDE, *paths], check=True, env=env)
    with np.load(paths[2]) as data:
        return dict(data)


# ---- comparison -----------------------------------------------------------------------
def diff(ours, ref) -> dict:
    ours, ref = np.asarray(ours, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    if ours.shape != ref.shape:
        raise ValueError(f"shapes differ: {ours.shape} vs {ref.shape}")
    err = float(np.max(np.abs(ours - ref))) if ours.size else 0.0
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    return {"max_abs": err, "scale": scale, "rel": err / scale if scale > 0 else err}


def merge(rows: list[dict]) -> dict:
    """One quantity over all its minibatches, parameters or updates: the largest error, relative
    to the largest magnitude it takes (a policy loss passes through ~0 at each update's first
    minibatch, where an error relative to that one value says nothing)."""
    err, scale = max(r["max_abs"] for r in rows), max(r["scale"] for r in rows)
    return {"max_abs": err, "scale": scale, "rel": err / scale if scale > 0 else err}


def ours_as_sb3_rollout(o: dict, u: int, gamma: float) -> dict:
    """Our rollout in SB3's representation: reward + gamma V(s_T) on a truncated (and not
    terminated) step, episode_starts = the previous step's done."""
    term, trunc = o[f"u{u}/buf/terminated"], o[f"u{u}/buf/truncated"]
    rewards = o[f"u{u}/buf/rewards"] + gamma * o[f"u{u}/buf/truncation_values"] * (trunc & ~term)
    dones = term | trunc
    starts = np.zeros_like(dones, dtype=np.float32)
    starts[1:] = dones[:-1]
    if u == 0:
        starts[0] = 1.0
    else:
        prev = o[f"u{u - 1}/buf/terminated"] | o[f"u{u - 1}/buf/truncated"]
        starts[0] = prev[-1]
    return {"observations": o[f"u{u}/buf/obs"], "actions": o[f"u{u}/buf/actions"][..., None],
            "rewards": rewards, "episode_starts": starts, "values": o[f"u{u}/buf/values"],
            "log_probs": o[f"u{u}/buf/log_probs"], "advantages": o[f"u{u}/buf/advantages"],
            "returns": o[f"u{u}/buf/returns"]}


def minibatch_index(perms: np.ndarray, u: int, i: int, batch_size: int, n: int) -> np.ndarray:
    """SB3's minibatch i of update u as our time-major indices."""
    per_epoch = -(-n // batch_size)
    epoch, j = divmod(i, per_epoch)
    return perms[u, epoch, j * batch_size:(j + 1) * batch_size]


def compare(o: dict, s: dict, updates: int, gamma: float, batch_size: int, n: int, perms,
            names: list[str]) -> dict:
    """Every quantity: ours (`o`) against the reference (`s`, SB3 or our other backend)."""
    rows: dict[str, list[dict]] = {}

    def add(name, ours, ref):
        rows.setdefault(name, []).append(diff(ours, ref))

    sb3_layout = "u0/buf/observations" in s
    for u in range(updates):
        mine = ours_as_sb3_rollout(o, u, gamma)
        theirs = s if sb3_layout else None
        ref = ({k: s[f"u{u}/buf/{k}"] for k in mine} if theirs is not None
               else ours_as_sb3_rollout(s, u, gamma))
        for k in mine:
            add(f"rollout/{k}", mine[k], ref[k])
        add("lr", o[f"u{u}/lr"], s[f"u{u}/lr"])
        if int(o[f"u{u}/n_minibatches"]) != int(s[f"u{u}/n_minibatches"]):
            raise AssertionError(f"update {u}: {int(o[f'u{u}/n_minibatches'])} vs "
                                 f"{int(s[f'u{u}/n_minibatches'])} minibatch steps")
        for i in range(int(o[f"u{u}/n_minibatches"])):
            k = f"u{u}/mb{i}"
            index_o = o[f"{k}/index"]
            index_s = s[f"{k}/index"] if f"{k}/index" in s else minibatch_index(perms, u, i, batch_size, n)
            if sorted(index_o.tolist()) != sorted(index_s.tolist()):
                raise AssertionError(f"{k}: the two minibatches hold different samples")
            order_o, order_s = np.argsort(index_o), np.argsort(index_s)
            for q in ("advantages", "ratio", "values", "returns", "entropy"):
                add(f"minibatch/{q}", o[f"{k}/{q}"][order_o], s[f"{k}/{q}"].reshape(-1)[order_s])
            for q in ("policy_loss", "value_loss", "entropy_loss", "loss", "grad_norm"):
                add(f"minibatch/{q}", o[f"{k}/{q}"], s[f"{k}/{q}"])
            for kind in ("grad_raw", "grad"):
                add(f"minibatch/{kind}", np.concatenate([o[f"{k}/{kind}/{p}"].ravel() for p in names]),
                    np.concatenate([s[f"{k}/{kind}/{p}"].ravel() for p in names]))
        add(f"weights/after_update_{u + 1}",
            np.concatenate([o[f"u{u}/weights/{p}"].ravel() for p in names]),
            np.concatenate([s[f"u{u}/weights/{p}"].ravel() for p in names]))
    return {name: merge(r) for name, r in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=os.path.join(HERE, "results", "ppo_parity.json"))
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not os.path.exists(SB3_PY):
        raise SystemExit(f"no SB3 venv at {SB3_PY}; see this script's docstring")
    results: dict = {"sb3": subprocess.run([SB3_PY, "-c", "import stable_baselines3 as s, torch; "
                                            "print(s.__version__, torch.__version__)"],
                                           capture_output=True, text=True, check=True).stdout.split(),
                     "torch": torch.__version__, "gymnasium": gym.__version__, "rel_tol": REL_TOL,
                     "named_differences": NAMED_DIFFERENCES, "scenarios": {}}
    for name in args.scenarios:
        scenario = SCENARIOS[name]
        t0 = time.perf_counter()
        probe, _ = build(scenario, "autograd")
        config = dataclasses.asdict(probe.config)
        init = {sb3_name(k): v.detach().numpy().copy() for k, v in probe.net.named_parameters()}
        names = list(init)
        n = config["n_steps"] * N_ENVS
        rng = np.random.default_rng(12345)
        actions = rng.integers(0, 2, size=(scenario["updates"] * config["n_steps"], N_ENVS))
        perms = np.stack([np.stack([rng.permutation(n) for _ in range(config["n_epochs"])])
                          for _ in range(scenario["updates"])])
        with tempfile.TemporaryDirectory() as tmp:
            sb3 = run_sb3(scenario, config, init, actions, perms, tmp)
        ours = {b: run_ours(scenario, b, init, actions, perms) for b in ("autograd", "fast")}
        try:
            ours["trainer"] = run_ours(scenario, "fast", init, actions, perms, via_trainer=True)
        except Exception as exc:  # noqa: BLE001 - reported, the other comparisons still stand
            ours["trainer"] = None
            trainer_error = f"{type(exc).__name__}: {exc}"
        updates = range(scenario["updates"])
        args_c = (scenario["updates"], config["gamma"], config["batch_size"], n, perms, names)
        # the initialisations themselves: orthogonal with the same gains (singular values all
        # equal to the gain: sqrt 2 hidden, 0.01 policy, 1 value) and zero biases, on both sides
        init_check = {}
        for k, v in init.items():
            ours_sv = (np.linalg.svd(v, compute_uv=False) if v.ndim == 2 else np.abs(v).max(keepdims=True))
            init_check[k] = {"ours": [float(ours_sv.min()), float(ours_sv.max())],
                             "sb3": [float(sb3[f"own_init/{k}"].min()), float(sb3[f"own_init/{k}"].max())]}
        row = {
            "initialisation_singular_values_or_max_abs_bias": init_check,
            "settings": {**scenario["sets"], "max_episode_steps": scenario["max_episode_steps"],
                         "updates": scenario["updates"], "n_envs": N_ENVS,
                         "n_steps": config["n_steps"], "batch_size": config["batch_size"],
                         "n_epochs": config["n_epochs"]},
            "truncations": int(sum(ours["fast"][f"u{u}/buf/truncated"].sum() for u in updates)),
            "terminations": int(sum(ours["fast"][f"u{u}/buf/terminated"].sum() for u in updates)),
            "expect_match": scenario["expect_match"],
            "autograd_vs_sb3": compare(ours["autograd"], sb3, *args_c),
            "fast_vs_sb3": compare(ours["fast"], sb3, *args_c),
            "fast_vs_autograd": compare(ours["fast"], ours["autograd"], *args_c),
        }
        keys = ["autograd_vs_sb3", "fast_vs_sb3", "fast_vs_autograd"]
        if ours["trainer"] is not None:
            row["trainer_vector_env"] = str(ours["trainer"]["vector_env"])
            row["trainer_vs_sb3"] = compare(ours["trainer"], sb3, *args_c)
            keys.append("trainer_vs_sb3")
        else:
            row["trainer_error"] = trainer_error
        for key in keys:
            worst = max(row[key].items(), key=lambda kv: kv[1]["rel"])
            row[f"{key}_worst"] = {"quantity": worst[0], **worst[1]}
            row[f"{key}_match"] = all(v["rel"] <= REL_TOL for v in row[key].values())
        row["seconds"] = time.perf_counter() - t0
        results["scenarios"][name] = row
        print(f"{name}: truncations {row['truncations']}, terminations {row['terminations']}")
        if "trainer_error" in row:
            print("  trainer path failed:", row["trainer_error"])
        for key in keys:
            w = row[f"{key}_worst"]
            print(f"  {key:18s} match={row[f'{key}_match']!s:5s} worst {w['quantity']}: "
                  f"max abs {w['max_abs']:.3g} (rel {w['rel']:.3g})")
        sys.stdout.flush()
    with open(args.json, "w") as fh:
        json.dump(results, fh, indent=2)
    print("wrote", args.json)


if __name__ == "__main__":
    main()
