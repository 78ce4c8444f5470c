"""Four Rooms (envs/fourrooms.py): the grid, its dynamics as the MDP sees them, the goal
checks and the eight hallway options."""

import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.fourrooms import HALLWAYS, FourRoomsEnv
from rlplaybook.envs.make import make_env
from rlplaybook.tabular import MDP


def test_the_grid_is_the_papers():
    env = make_env("rlplaybook/FourRooms-v0")
    inner = env.unwrapped
    assert inner.n_states == 104 and env.observation_space.n == 104 and env.action_space.n == 4
    assert inner.goal == HALLWAYS["east"] == (7, 9)
    sizes = {room: inner.room_states(room).size for room in ("north-west", "north-east", "south-west",
                                                              "south-east")}
    assert sizes == {"north-west": 25, "north-east": 30, "south-west": 25, "south-east": 20}
    assert sum(sizes.values()) + len(HALLWAYS) == 104
    env.close()


def test_moves_succeed_with_two_thirds_and_slip_one_ninth_each():
    env = FourRoomsEnv()
    mdp = MDP.from_gymnasium(env, gamma=0.9)
    s = env.state_of((2, 2))  # open on all four sides
    P = mdp.dense_P()[s]
    for a, (dr, dc) in enumerate(((-1, 0), (0, 1), (1, 0), (0, -1))):
        assert P[a, env.state_of((2 + dr, 2 + dc))] == pytest.approx(2 / 3)
        others = [env.state_of((2 + r, 2 + c)) for b, (r, c) in enumerate(((-1, 0), (0, 1), (1, 0), (0, -1)))
                  if b != a]
        np.testing.assert_allclose(P[a, others], 1 / 9)
    corner = env.state_of((1, 1))  # up and left bump the walls: stay put with 1/9 + 1/9 + 2/3
    assert mdp.dense_P()[corner, 0, corner] == pytest.approx(2 / 3 + 1 / 9)
    # the sampler agrees with the table (one (s, a), 9000 draws, 4 sigma)
    env.reset(seed=0)
    hits = 0
    for _ in range(9000):
        env.s = s
        nxt, *_ = env.step(1)
        hits += nxt == env.state_of((2, 3))
    assert abs(hits / 9000 - 2 / 3) < 4 * np.sqrt(2 / 9 / 9000)


def test_goal_reward_and_the_minus_one_variant():
    env = FourRoomsEnv(goal=(1, 2), start=(1, 1))
    env.reset(seed=1)
    total, done = 0.0, False
    while not done:
        env.s = env.state_of((1, 1))
        _, reward, done, _, _ = env.step(1)
        total += reward
    assert total == 1.0
    steps = FourRoomsEnv(step_reward=-1.0, goal_reward=0.0)
    assert all(o[2] == -1.0 for o in steps.P[0][0])


@pytest.mark.parametrize("goal, match", [((13, 2), r"goal = \(13, 2\) is outside the grid"),
                                         ((0, 0), r"goal = \(0, 0\) is a wall"),
                                         ((6, 6), r"goal = \(6, 6\) is a wall"),
                                         ("x", r"goal = 'x' is not a \(row, col\) pair")])
def test_a_goal_outside_the_grid_or_in_a_wall_is_one_line_naming_it(goal, match):
    with pytest.raises(ConfigError, match=match) as info:
        FourRoomsEnv(goal=goal)
    assert "\n" not in str(info.value) and "allowed: a free cell" in str(info.value)
    with pytest.raises(ConfigError, match="is a wall"):
        FourRoomsEnv().set_goal((6, 6))


def test_hallway_options_walk_shortest_paths_to_their_hallway():
    env = FourRoomsEnv()
    options = env.hallway_options()
    assert len(options) == 8
    for option in options:
        target = env.state_of(HALLWAYS[option["name"].split("_to_")[1]])
        assert option["termination"][target] == 1.0 and not option["initiation"][target]
        for s in np.flatnonzero(option["initiation"]):  # follow the policy without slips
            steps = 0
            while s != target:
                assert option["termination"][s] == 0.0
                s = env.successor[s, option["policy"][s]]
                steps += 1
                assert steps <= 12
        room = option["name"].split("_to_")[0]
        assert option["initiation"].sum() == env.room_states(room).size + 1  # + its other hallway
