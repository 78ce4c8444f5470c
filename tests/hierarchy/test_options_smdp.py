"""Options and SMDP planning (hierarchy/options.py, smdp.py): bad options are one-line
errors, primitive options' models are the one-step model, and SMDP value iteration with the
hallway options beside the primitives converges in fewer sweeps than with primitives alone."""

import numpy as np
import pytest
from gymnasium.spaces import Discrete

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.fourrooms import FourRoomsEnv
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.hierarchy import (
    Option,
    interruption_policy,
    option_models,
    option_set,
    primitive_options,
    smdp_value_iteration,
)
from rlplaybook.hierarchy.learners import IntraOptionQLearning, OptionQConfig, SMDPQLearning
from rlplaybook.tabular import MDP, QLearning, TabularConfig, policy_evaluation, value_iteration


@pytest.fixture(scope="module")
def rooms():
    env = FourRoomsEnv()
    return env, MDP.from_gymnasium(env, gamma=0.9)


def test_an_option_with_an_empty_initiation_set_is_refused():
    with pytest.raises(ConfigError, match="option 'nowhere' has an empty initiation set; allowed: a mask"):
        Option("nowhere", np.zeros(4, dtype=bool), np.zeros(4, dtype=np.int64), np.ones(4))
    with pytest.raises(ConfigError, match=r"termination must be \[S\] = \(4,\) probabilities in \[0, 1\]"):
        Option("o", np.ones(4, dtype=bool), np.zeros(4, dtype=np.int64), np.full(4, 1.5))


def test_an_unknown_option_set_names_the_allowed_ones(rooms):
    env, mdp = rooms
    with pytest.raises(ConfigError, match=r"unknown option set 'hallway'; did you mean 'hallways'") as info:
        option_set("hallway", env, mdp.n_states, 4)
    assert "allowed: hallways, hallways+primitives, primitives" in str(info.value)
    with pytest.raises(ConfigError, match="unknown option_set 'rooms'"):
        IntraOptionQLearning(OptionQConfig(option_set="rooms"), Discrete(104), Discrete(4), 1, 0)
    with pytest.raises(EnvError, match="defines no hallway options.*allowed here: 'primitives'"):
        option_set("hallways", GridWorldEnv(), 16, 4)


def test_primitive_option_models_are_the_one_step_model(rooms):
    _, mdp = rooms
    models = option_models(mdp, primitive_options(mdp.n_states, 4, mdp.terminal))
    live = ~mdp.terminal
    np.testing.assert_allclose(models.R[live], mdp.R[live], atol=1e-12)
    np.testing.assert_allclose(models.P[live], mdp.gamma * mdp.dense_P()[live], atol=1e-12)


def test_smdp_value_iteration_with_hallway_options_needs_fewer_sweeps(rooms):
    env, mdp = rooms
    V_star = value_iteration(mdp, tol=1e-12).V
    sweeps = {}
    for name in ("primitives", "hallways+primitives"):
        result = smdp_value_iteration(mdp, option_set(name, env, mdp.n_states, 4, mdp.terminal), tol=1e-6)
        sweeps[name] = result.sweeps
        np.testing.assert_allclose(result.V, V_star, atol=1e-4)  # primitives included: same optimum
    # measured (docs/hierarchical.md): 59 sweeps with primitives alone, 42 with hallways beside them
    assert sweeps == {"primitives": 59, "hallways+primitives": 42}
    hallways_only = smdp_value_iteration(mdp, option_set("hallways", env, mdp.n_states, 4, mdp.terminal))
    assert hallways_only.sweeps == 13 and (hallways_only.V <= V_star + 1e-9).all()
    # planning with options then executing with interruption is optimal here
    options = option_set("hallways+primitives", env, mdp.n_states, 4, mdp.terminal)
    result = smdp_value_iteration(mdp, options, tol=1e-10)
    pi = interruption_policy(result.Q, options, 4)
    np.testing.assert_allclose(policy_evaluation(mdp, pi).V, V_star, atol=1e-6)


def test_intra_option_q_learning_on_primitives_is_q_learning():
    env = FourRoomsEnv()
    ours = IntraOptionQLearning(OptionQConfig(option_set="primitives", alpha=0.3, gamma=0.9), Discrete(104),
                                Discrete(4), 1, 0)
    flat = QLearning(TabularConfig(alpha=0.3, gamma=0.9), Discrete(104), Discrete(4), 1, 0)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(500):
        s = np.array([env.s])
        a = rng.integers(0, 4, size=1)
        s2, r, term, trunc, _ = env.step(int(a[0]))
        tr = Transition(s, a, np.array([r]), np.array([s2]), np.array([term]), np.array([trunc]))
        ours.observe(tr)
        flat.observe(tr)
        if term:
            env.reset()
    np.testing.assert_allclose(ours.Q, flat.Q, atol=1e-12)


def test_smdp_q_learning_updates_once_per_option_with_its_discounted_return():
    agent = SMDPQLearning(OptionQConfig(alpha=1.0, gamma=0.5), Discrete(104), Discrete(4), 1, 0)
    agent.bind_env(FourRoomsEnv())
    o = 0  # north-west_to_north; run it by hand for three steps that do not end it
    agent.current[:] = o
    agent.started_in[:] = 10
    for reward in (1.0, 2.0):
        agent.observe(Transition(np.array([10]), np.array([1]), np.array([reward]), np.array([11]),
                                 np.array([False]), np.array([False])))
        assert agent.Q.sum() == 0  # nothing learned while the option runs
    north = FourRoomsEnv().state_of((3, 6))
    agent.observe(Transition(np.array([11]), np.array([1]), np.array([4.0]), np.array([north]),
                             np.array([False]), np.array([False])))
    assert agent.Q[10, o] == pytest.approx(1.0 + 0.5 * 2.0 + 0.25 * 4.0)  # max Q(s', .) = 0
    assert agent.current[0] == -1


def test_intra_option_q_learning_refuses_stochastic_option_policies():
    agent = IntraOptionQLearning(OptionQConfig(option_set="primitives"), Discrete(3), Discrete(2), 1, 0)
    coin = Option("coin", np.ones(3, dtype=bool), np.full((3, 2), 0.5), np.ones(3))
    with pytest.raises(ConfigError, match=r"needs deterministic option policies .*option 'coin' is stochastic") as info:
        agent.set_options([coin])
    assert "\n" not in str(info.value)
