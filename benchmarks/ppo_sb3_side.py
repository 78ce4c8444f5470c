"""The Stable-Baselines3 half of benchmarks/ppo_parity.py; runs under benchmarks/.venv-sb3.

    benchmarks/.venv-sb3/bin/python benchmarks/ppo_sb3_side.py JOB.json JOB.npz OUT.npz

Reads a job written by ppo_parity.py (the scenario's hyper-parameters, our initial weights
under SB3's parameter names, the actions to take, the minibatch permutations) and runs SB3's
own code path unchanged: `make_vec_env` (DummyVecEnv + Monitor), `PPO._setup_learn`,
`collect_rollouts` (its truncation bootstrap, its RolloutBuffer and GAE) and `train()`.
Only three things are steered, none of them arithmetic:

- the sampled actions: `CategoricalDistribution.get_actions` returns the job's actions
  (SB3 still computes V(s) and log pi(a|s) of them in `ActorCriticPolicy.forward`);
- the minibatch order: `np.random.permutation` (what `RolloutBuffer.get` draws each epoch)
  returns the job's permutation, mapped from our time-major to SB3's env-major flattening;
- observation: `torch.nn.utils.clip_grad_norm_` and `optimizer.step` are wrapped to record,
  per minibatch, the gradient before and after clipping and the loss terms `train()` holds
  in its frame (read with sys._getframe, not recomputed).

Writes everything to OUT.npz; ppo_parity.py compares it with our side.
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch as th  # noqa: E402

th.set_num_threads(1)

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.distributions import CategoricalDistribution  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402


def main(job_path: str, data_path: str, out_path: str) -> None:
    with open(job_path) as fh:
        job = json.load(fh)
    data = np.load(data_path)
    c = job["config"]
    n_envs, n_steps, updates = job["n_envs"], c["n_steps"], job["updates"]
    env_kwargs = {"max_episode_steps": job["max_episode_steps"]} if job["max_episode_steps"] else None
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=job["seed"], env_kwargs=env_kwargs)

    def schedule(value, kind):
        return (lambda progress_remaining: progress_remaining * value) if kind == "linear" else value

    model = PPO(
        "MlpPolicy", env, learning_rate=schedule(c["lr"], c["lr_schedule"]), n_steps=n_steps,
        batch_size=c["batch_size"], n_epochs=c["n_epochs"], gamma=c["gamma"], gae_lambda=c["gae_lambda"],
        clip_range=schedule(c["clip_eps"], c["clip_schedule"]), clip_range_vf=c["clip_value"],
        normalize_advantage=c["normalize_advantages"], ent_coef=c["ent_coef"], vf_coef=c["vf_coef"],
        max_grad_norm=c["max_grad_norm"], target_kl=c["target_kl"], seed=job["seed"], device="cpu",
        verbose=0,
    )
    names = [n for n, _ in model.policy.named_parameters()]
    if names != job["sb3_names"]:
        raise SystemExit(f"SB3 parameter names changed: {names}")
    out: dict[str, np.ndarray] = {}
    with th.no_grad():
        for name, p in model.policy.named_parameters():  # SB3's own initialisation, summarised
            out[f"own_init/{name}"] = (th.linalg.svdvals(p).numpy() if p.dim() == 2
                                       else p.abs().max().reshape(1).numpy())
            p.copy_(th.from_numpy(data[f"init/{name}"]))
    model.policy.optimizer.param_groups[0]["lr"] = model.lr_schedule(1.0)

    # ---- steering: actions and minibatch order ------------------------------------------
    actions = data["actions"]  # [updates * n_steps, n_envs]
    cursor = {"t": 0, "perm": 0}

    def forced_actions(self, deterministic=False):
        a = th.as_tensor(actions[cursor["t"]], dtype=th.int64)
        cursor["t"] += 1
        return a

    CategoricalDistribution.get_actions = forced_actions
    perms = data["perms"].reshape(-1, n_steps * n_envs)  # ours: time-major index t * N + e
    perms_sb3 = (perms % n_envs) * n_steps + perms // n_envs  # SB3: env-major index e * T + t

    def permutation(n):
        if n != n_steps * n_envs:
            raise RuntimeError(f"unexpected np.random.permutation({n})")
        p = perms_sb3[cursor["perm"]]
        cursor["perm"] += 1
        return p.copy()

    np.random.permutation = permutation

    # ---- observation: per-minibatch records ---------------------------------------------
    mb = {"u": 0, "i": 0}
    params = list(model.policy.parameters())
    original_clip = th.nn.utils.clip_grad_norm_

    def clip(parameters, max_norm, *args, **kwargs):
        key = f"u{mb['u']}/mb{mb['i']}"
        for name, p in zip(names, params):
            out[f"{key}/grad_raw/{name}"] = p.grad.detach().numpy().copy()
        norm = original_clip(parameters, max_norm, *args, **kwargs)
        out[f"{key}/grad_norm"] = np.float64(norm)
        return norm

    th.nn.utils.clip_grad_norm_ = clip
    optimizer = model.policy.optimizer
    original_step = optimizer.step

    def step(*args, **kwargs):
        frame = sys._getframe(1).f_locals  # PPO.train's locals at its optimizer step
        key = f"u{mb['u']}/mb{mb['i']}"
        rd = frame["rollout_data"]
        for local in ("advantages", "ratio", "values", "log_prob"):
            out[f"{key}/{local}"] = frame[local].detach().numpy().copy()
        out[f"{key}/entropy"] = (np.full(len(rd.returns), np.nan) if frame["entropy"] is None
                                 else frame["entropy"].detach().numpy().copy())
        out[f"{key}/returns"] = rd.returns.numpy().copy()
        out[f"{key}/old_log_prob"] = rd.old_log_prob.numpy().copy()
        for local in ("policy_loss", "value_loss", "entropy_loss", "loss"):
            out[f"{key}/{local}"] = np.float64(frame[local].item())
        for name, p in zip(names, params):
            out[f"{key}/grad/{name}"] = p.grad.detach().numpy().copy()
        mb["i"] += 1
        return original_step(*args, **kwargs)

    optimizer.step = step

    # ---- SB3's learn() loop, one rollout + train() at a time ----------------------------
    total, callback = model._setup_learn(job["total_steps"], None, True, "parity", False)
    callback.on_training_start(locals(), globals())
    buf = model.rollout_buffer
    for u in range(updates):
        mb["u"], mb["i"] = u, 0
        if not model.collect_rollouts(model.env, callback, buf, n_rollout_steps=n_steps):
            raise RuntimeError("collect_rollouts stopped early")
        for name in ("observations", "actions", "rewards", "episode_starts", "values", "log_probs",
                     "advantages", "returns"):
            out[f"u{u}/buf/{name}"] = np.asarray(getattr(buf, name)).copy()
        model._update_current_progress_remaining(model.num_timesteps, total)
        model.train()
        out[f"u{u}/lr"] = np.float64(optimizer.param_groups[0]["lr"])
        out[f"u{u}/n_minibatches"] = np.int64(mb["i"])
        for name, p in zip(names, params):
            out[f"u{u}/weights/{name}"] = p.detach().numpy().copy()
    if cursor["t"] != len(actions):
        raise RuntimeError(f"used {cursor['t']} of {len(actions)} forced action rows")
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:4])
