"""Domain randomization: our parameterizable envs, parameter spaces and their errors, the
wrapper (dynamics, sensors, delay, worst case), ADR, held-out evaluation, and the learning
tests (ADR widens as PPO improves; randomized training keeps a higher held-out return)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.make import make_env
from rlplaybook.experiment import run
from rlplaybook.randomization.extension import adversarial_set, scaled_bounds
from rlplaybook.randomization.space import ParamRange, env_parameters, parse_space
from rlplaybook.randomization.wrappers import RandomizedEnv

QUIET = {"tensorboard": False, "progress": "off"}
CARTPOLE = "rlplaybook/CartPoleParam-v0"
# RL-Baselines3-Zoo's PPO settings for CartPole (as presets/ppo/CartPole-v1.yaml)
PPO = {"n_envs": 8, "n_steps": 32, "batch_size": 256, "gae_lambda": 0.8, "gamma": 0.98, "n_epochs": 20,
       "ent_coef": 0.0, "lr": 0.001, "lr_schedule": "linear", "clip_eps": 0.2, "clip_schedule": "linear", **QUIET}


def rows_of(run_dir):
    return [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]


def test_our_cartpole_and_pendulum_match_gymnasium_at_nominal_parameters():
    for ours, theirs, action in ((CARTPOLE, "CartPole-v1", lambda rng: int(rng.integers(2))),
                                 ("rlplaybook/PendulumParam-v0", "Pendulum-v1",
                                  lambda rng: rng.uniform(-2, 2, 1).astype(np.float32))):
        a, b = make_env(ours), gym.make(theirs)
        oa, _ = a.reset(seed=5)
        ob, _ = b.reset(seed=5)
        np.testing.assert_allclose(oa, ob, atol=1e-6)
        rng = np.random.default_rng(0)
        for _ in range(60):
            act = action(rng)
            ra, rb = a.step(act), b.step(act)
            np.testing.assert_allclose(ra[0], rb[0], atol=1e-4)
            assert ra[1] == pytest.approx(rb[1], abs=1e-4) and ra[2] == rb[2]
            if ra[2]:
                break


def test_parameters_change_the_dynamics():
    env = make_env(CARTPOLE).unwrapped
    env.reset(seed=0)
    start = env.state.copy()
    env.step(1)
    nominal = env.state.copy()
    env.set_params(length=0.1, masspole=1.0)
    env.state = start.copy()
    env.step(1)
    assert abs(env.state[3] - nominal[3]) > 1e-3  # a short, heavy pole turns differently
    with pytest.raises(ConfigError, match=r"unknown parameter of CartPoleParam 'lenght'; did you mean 'length'"):
        env.set_params(lenght=1.0)


@pytest.mark.parametrize("spec, message", [
    ({"lenght": [0.1, 1.0]}, r"unknown parameter in randomize for env .*'lenght'; did you mean 'length'"),
    ({"length": [1.0, 0.1]}, r"randomize.length: range \[1, 0.1\] is inverted"),
    ({"length": [0.0, 1.0, "log"]}, r"log-uniform range \[0, 1\] needs low > 0"),
    ({"length": [-1.0, 1.0, "log"]}, r"log-uniform range \[-1, 1\] needs low > 0"),
    ({"length": [0.1, 1.0, "cubic"]}, r"third entry 'cubic' must be 'log' or 'uniform'"),
    ({"length": 0.5}, r"expected \[low, high\] or \[low, high, log\]"),
    ({"length": ["a", 1]}, r"low and high must be numbers"),
    ({"obs_noise": [-0.1, 0.1]}, r"must be >= 0"),
])
def test_bad_parameter_spaces_are_one_line_errors(spec, message):
    allowed = env_parameters(make_env(CARTPOLE))
    with pytest.raises(ConfigError, match=message):
        parse_space(spec, allowed, "randomize", CARTPOLE)


@pytest.mark.parametrize("sets, message", [
    ({"randomize": "{lenght: [0.1, 1.0]}"}, r"did you mean 'length'"),
    ({"randomize_heldout": "{length: [0.1, 1.0]}", "adr": True, "adr_success_return": 10}, r"adr and adversarial_fraction need ranges"),
    ({"randomize": "{length: [0.1, 1.0]}", "adversarial_fraction": 1.5}, r"'adversarial_fraction': value 1.5 is out of range"),
    ({"randomize": "{length: [0.1, 1.0]}", "adr_init_scale": 0}, r"adr_init_scale"),
    ({"randomize": "[0.1, 1.0]"}, r"'randomize': value '\[0.1, 1.0\]' is not a dict"),
])
def test_bad_randomization_settings_fail_before_anything_is_written(sets, message, tmp_path):
    with pytest.raises(ConfigError, match=message):
        spec = run.resolve("random", CARTPOLE, sets={**sets, **QUIET})
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


def test_adr_needs_a_success_signal(tmp_path):
    with pytest.raises(ConfigError, match=r"adr needs a success signal: env 'CartPole-v1' reports no is_success"):
        run.train(run.resolve("random", "CartPole-v1", sets={"randomize": {"obs_noise": [0, 0.1]}, "adr": True,
                                                             **QUIET}), str(tmp_path / "r"))
    assert not (tmp_path / "r").exists()


def test_sensor_noise_needs_a_float_observation(tmp_path):
    with pytest.raises(ConfigError, match=r"obs_noise needs a float Box observation"):
        run.train(run.resolve("random", "rlplaybook/GridWorld-v0",
                              sets={"randomize": {"obs_noise": [0.0, 0.1]}, **QUIET}), str(tmp_path / "r"))


def test_wrapper_draws_in_range_log_uniformly_and_reproducibly():
    ranges = [ParamRange("length", 0.1, 1.0, log=True), ParamRange("masspole", 0.1, 0.3)]
    env = RandomizedEnv(make_env(CARTPOLE), ranges)
    draws = []
    for i in range(400):
        env.reset(seed=i)
        draws.append((env.unwrapped.params["length"], env.unwrapped.params["masspole"]))
    draws = np.array(draws)
    assert draws[:, 0].min() >= 0.1 and draws[:, 0].max() <= 1.0
    assert draws[:, 1].min() >= 0.1 and draws[:, 1].max() <= 0.3
    # log-uniform: half the draws below the geometric mean sqrt(0.1), not the midpoint 0.55
    assert np.mean(draws[:, 0] < np.sqrt(0.1)) == pytest.approx(0.5, abs=0.08)
    env.reset(seed=7)
    again = env.unwrapped.params["length"]
    env.reset(seed=7)
    assert env.unwrapped.params["length"] == again


def test_sensor_noise_bias_and_action_delay():
    env = RandomizedEnv(make_env(CARTPOLE), [ParamRange("obs_bias", 0.5, 0.5)])
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, env.unwrapped.state.astype(np.float32) + 0.5, atol=1e-6)
    env = RandomizedEnv(make_env(CARTPOLE), [ParamRange("obs_noise", 0.1, 0.1)])
    obs, _ = env.reset(seed=0)
    noise = obs - env.unwrapped.state
    assert 0.02 < np.abs(noise).mean() < 0.3
    delayed = RandomizedEnv(make_env(CARTPOLE), [ParamRange("action_delay", 2, 2)])
    plain = make_env(CARTPOLE)
    delayed.reset(seed=1)
    plain.reset(seed=1)
    actions = [1, 1, 0, 0, 1]
    executed = [1, 1, 1, 1, 0]  # a_t - 2, the first action filling the first two steps
    for a, b in zip(actions, executed):
        np.testing.assert_allclose(delayed.step(a)[0], plain.step(b)[0])


def test_adr_bounds_scale_about_the_nominal_value():
    r = ParamRange("length", 0.1, 2.0, log=True)
    lo, hi = scaled_bounds(r, 0.5, 0.5)
    assert lo == pytest.approx(np.sqrt(0.1 * 0.5)) and hi == pytest.approx(np.sqrt(2.0 * 0.5))
    assert scaled_bounds(r, 0.5, 1.0) == pytest.approx((0.1, 2.0))
    assert scaled_bounds(ParamRange("m", 0.0, 1.0), 0.1, 0.0) == pytest.approx((0.1, 0.1))
    corners = adversarial_set([r, ParamRange("m", 0.0, 1.0)], 8, 0)
    assert len(corners) == 4 and {"length": 0.1, "m": 1.0} in corners


def test_worst_case_sampling_runs_the_weakest_member(tmp_path):
    spec = run.resolve("random", CARTPOLE, sets={
        "randomize": {"length": [0.05, 2.0], "force_mag": [2.0, 10.0]}, "adversarial_fraction": 0.5,
        "adr_window": 10, "n_envs": 2, **QUIET}, flags={"total_steps": 4000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [r for r in rows_of(run_dir) if "randomization/adversarial_return" in r]
    assert rows
    # the random policy does worst with a short pole and a weak push: the set's minimum return
    # stays below the return under the whole training range
    assert np.mean([r["randomization/adversarial_return"] for r in rows]) < \
        np.mean([r["randomization/return_mean"] for r in rows])


def test_heldout_evaluation_is_logged_beside_the_training_distribution(tmp_path):
    spec = run.resolve("random", CARTPOLE, sets={
        "randomize": {"length": [0.4, 0.6]}, "randomize_heldout": {"length": [0.05, 0.06]},
        "eval_every": 1000, "eval_episodes": 4, **QUIET}, flags={"total_steps": 2000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = rows_of(run_dir)
    train = [r["eval/return_mean"] for r in rows if "eval/return_mean" in r]
    held = [r["eval_heldout/return_mean"] for r in rows if "eval_heldout/return_mean" in r]
    assert len(train) == len(held) == 2
    assert np.mean(held) < np.mean(train)  # a random policy drops a 6 cm pole at once


@pytest.mark.parametrize("vectorization", ["sync", "async"])
def test_adr_bounds_reach_sync_and_async_envs(vectorization, tmp_path):
    spec = run.resolve("random", CARTPOLE, sets={
        "randomize": {"length": [0.1, 2.0, "log"]}, "adr": True, "adr_success_return": 1e9,
        "adr_window": 5, "n_envs": 2, "vectorization": vectorization, **QUIET}, flags={"total_steps": 1500})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [r for r in rows_of(run_dir) if "randomization/range_scale" in r]
    assert rows[-1]["randomization/range_scale"] < 0.1  # never succeeds: ranges narrow
    assert rows[-1]["randomization/length_high"] < rows[0]["randomization/length_high"]


def test_mujoco_masses_and_friction_are_scaled():
    pytest.importorskip("mujoco")
    env = make_env("Hopper-v5")
    mass = env.unwrapped.model.body_mass.copy()
    wrapped = RandomizedEnv(env, [ParamRange("mass_scale", 2.0, 2.0), ParamRange("friction_scale", 0.5, 0.5)])
    friction = env.unwrapped.model.geom_friction.copy()
    wrapped.reset(seed=0)
    np.testing.assert_allclose(env.unwrapped.model.body_mass, 2.0 * mass)
    np.testing.assert_allclose(env.unwrapped.model.geom_friction, 0.5 * friction)


def test_env_without_parameters_only_takes_sensor_and_delay_ranges(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown parameter in randomize for env 'CartPole-v1':? 'length'"):
        run.train(run.resolve("random", "CartPole-v1", sets={"randomize": {"length": [0.1, 1]}, **QUIET}),
                  str(tmp_path / "r"))
    spec = run.resolve("random", "CartPole-v1", sets={"randomize": {"obs_noise": [0, 0.01]}, **QUIET},
                       flags={"total_steps": 200})
    run.train(spec, str(tmp_path / "ok"), console=False)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adr_widens_the_ranges_as_ppo_learns(tmp_path, seed):
    """Success = an episode of 100+ steps; ranges narrow while PPO still fails, then widen.
    ADR's rule s <- s (1 + alpha (p_hat - p_low)) widens only while the success rate is above
    p_low = 0.5 and so holds it near 0.5 once the ranges can grow: the late success rate sits
    at that equilibrium, and a window of the last 3 updates read 1.0 / 0.67 / 1.0 on one
    machine and 1.0 / 0.5 / 1.0 on another. Hence the last 10 updates, judged against the
    equilibrium: measured 0.66 / 0.59 / 0.88 (seeds 0 / 1 / 2); early success 0 on each,
    smallest range scale 0.01, final scale 7.1x / 55x / 23x the smallest."""
    spec = run.resolve("ppo", CARTPOLE, sets={
        **PPO, "randomize": {"length": [0.1, 2.0, "log"], "masspole": [0.05, 1.0, "log"]}, "adr": True,
        "adr_success_return": 100, "adr_alpha": 1.0, "adr_window": 10, "adr_init_scale": 0.2, "seed": seed},
        flags={"total_steps": 30_000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [r for r in rows_of(run_dir) if "randomization/range_scale" in r]
    scale = np.array([r["randomization/range_scale"] for r in rows])
    success = np.array([r["randomization/success_rate"] for r in rows])
    low = int(np.argmin(scale))
    print(f"ADR seed {seed}: {len(rows)} updates, success {success.round(2).tolist()}, "
          f"scale {scale.round(3).tolist()}, "
          f"length [{rows[-1]['randomization/length_low']:.3f}, {rows[-1]['randomization/length_high']:.3f}]")
    assert success[:3].mean() < 0.5 and scale[low] < 0.2  # early failures narrow the ranges
    assert success[-10:].mean() >= 0.4  # PPO still succeeds at about ADR's equilibrium rate (0.5)
    assert scale[-1] >= 3 * scale[low]  # and they widen again as the agent improves
    assert rows[-1]["randomization/length_high"] > rows[low]["randomization/length_high"]


@pytest.mark.slow
def test_randomized_pole_length_and_mass_keep_a_higher_heldout_return(tmp_path):
    """Held out: short heavy poles (length 0.12-0.2, masspole 1.2-2), outside the training mass
    range. PPO 40k steps on seeds 0-2, nominal training against randomized training, final
    evaluations (20 episodes). Measured (train distribution / held-out): nominal 500 / 156,
    500 / 169, 479 / 178; randomized 400 / 342, 496 / 421, 220 / 186 (seeds 3-4, not asserted:
    nominal 495 / 389, 500 / 167; randomized 467 / 396, 500 / 455). The held-out gain is large on
    most seeds and small on some (seed 2: +7), so the median gain is what is asserted, with a
    floor that no seed may fall below."""
    heldout = {"length": [0.12, 0.2, "log"], "masspole": [1.2, 2.0, "log"]}
    randomized = {"randomize": {"length": [0.1, 0.5, "log"], "masspole": [0.1, 1.0, "log"]}}
    results: dict[str, list[tuple[float, float]]] = {"nominal": [], "randomized": []}
    for seed in (0, 1, 2):
        for name, extra in (("nominal", {}), ("randomized", randomized)):
            spec = run.resolve("ppo", CARTPOLE, sets={**PPO, **extra, "randomize_heldout": heldout,
                                                      "eval_episodes": 20, "seed": seed},
                               flags={"total_steps": 40_000})
            summary, run_dir = run.train(spec, str(tmp_path / f"{name}-{seed}"), console=False)
            held = [r["eval_heldout/return_mean"] for r in rows_of(run_dir) if "eval_heldout/return_mean" in r]
            results[name].append((summary["eval/return_mean"], held[-1]))
    print("train-distribution / held-out return per seed:", results)
    nominal_train = [train for train, _ in results["nominal"]]
    randomized_train = [train for train, _ in results["randomized"]]
    gains = [r[1] - n[1] for r, n in zip(results["randomized"], results["nominal"])]
    assert np.median(nominal_train) >= 450 and min(nominal_train) >= 400  # both learn their task
    assert np.median(randomized_train) >= 350 and min(randomized_train) >= 150
    assert np.median(gains) >= 100 and min(gains) >= -50, gains
