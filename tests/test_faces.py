"""The Gymnasium and PettingZoo faces: API checkers, agreement with TorchRL, seeding, actions."""

from __future__ import annotations

import importlib
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env, data_equivalence
from hypothesis import given
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test

import deepnoma.envs
from deepnoma import grid as G
from deepnoma.actions import check_actions_numpy, check_move, plain_moves
from deepnoma.config import load_config
from deepnoma.envs import (
    ActionError,
    UavNomaEnv,
    UavNomaGymEnv,
    UavNomaParallelEnv,
    check_actions,
    check_joint_actions,
    draw_user_sequence,
    joint_action_mask,
    joint_actions,
    split_joint_actions,
)
from deepnoma.errors import ConfigError, UserError

torch.set_num_threads(1)


# ---------------------------------------------------------------------- API checkers
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("preset", ["paper_2uav", "tiny_1uav"])
def test_gym_check_env_direct(preset: str) -> None:
    env = UavNomaGymEnv(preset)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    assert env.observation_space.shape == (2 * env.sim.n_uavs,)


@pytest.mark.filterwarnings("error")
def test_gym_check_env_via_make() -> None:
    env = gymnasium.make("deepnoma/UavNoma-v0")
    assert isinstance(env.unwrapped, UavNomaGymEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.filterwarnings("error")
def test_gym_registration_is_idempotent() -> None:
    importlib.reload(deepnoma.envs)  # would warn "Overriding environment" if re-registered
    assert gymnasium.spec("deepnoma/UavNoma-v0").entry_point.endswith(":UavNomaGymEnv")


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
def test_pettingzoo_parallel_api(preset: str) -> None:
    env = UavNomaParallelEnv(preset)
    parallel_api_test(env, num_cycles=1000)
    n = load_config(preset).scenario.n_uavs
    assert env.possible_agents == [f"uav_{i}" for i in range(n)]
    assert env.agents == []  # the episode ran out (truncation) within num_cycles
    assert env.observation_space("uav_0").shape == (2 + 3 * n,)


# ---------------------------------------------------------------------- the faces agree
@pytest.mark.parametrize("preset", ["paper_2uav", "small_2uav"])
def test_three_faces_agree(preset: str) -> None:
    scenario = load_config(preset).scenario
    start = scenario.test_start
    t = scenario.episode_length
    draws = draw_user_sequence(scenario, t, seed=3)

    trl = UavNomaEnv(scenario, batch_size=1, start_cells=start)
    trl.replay_users(draws)
    gym_env = UavNomaGymEnv(scenario, start_cells=start)
    pz = UavNomaParallelEnv(scenario, start_cells=start)
    agents = pz.possible_agents

    td = trl.reset()
    _, info = gym_env.reset(seed=11, options={"user_draws": draws})
    _, pz_infos = pz.reset(seed=12, options={"user_draws": draws.numpy()})
    rng = np.random.default_rng(0)
    rewards, collisions = [], 0
    for step in range(t):
        mask = td["agents", "action_mask"][0].numpy()
        np.testing.assert_array_equal(info["action_mask"], mask.astype(np.int8))
        for i, a in enumerate(agents):
            np.testing.assert_array_equal(pz_infos[a]["action_mask"], mask[i].astype(np.int8))
        action = np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64)

        td["agents", "action"] = torch.as_tensor(action).view(1, -1)
        td = trl.step(td)
        _, reward, terminated, truncated, info = gym_env.step(action)
        pz_obs, pz_rew, pz_term, pz_trunc, pz_infos = pz.step(
            {a: int(action[i]) for i, a in enumerate(agents)}
        )

        nxt = td["next"]
        assert reward == nxt["reward"].item()
        assert [pz_rew[a] for a in agents] == nxt["agents", "reward"][0, :, 0].tolist()
        pos = nxt["agents", "info", "position"][0].numpy()
        np.testing.assert_array_equal(info["positions"], pos)
        for i, a in enumerate(agents):
            np.testing.assert_array_equal(pz_infos[a]["position"], pos[i])
            np.testing.assert_array_equal(pz_obs[a], nxt["agents", "observation"][0, i].numpy())
        np.testing.assert_array_equal(info["users"], nxt["users"][0].numpy())
        np.testing.assert_array_equal(info["assoc"], nxt["assoc"][0].numpy())
        assert info["per_uav_reward"].tolist() == [pz_rew[a] for a in agents]
        last = step == t - 1
        assert truncated is last and nxt["truncated"].item() is last
        assert all(v is last for v in pz_trunc.values())
        assert terminated is False and not any(pz_term.values())
        rewards.append(reward)
        collisions += info["collision"]
        td = nxt
    assert pz.agents == []
    assert any(r > 0 for r in rewards)  # users were served: the comparison is not all zeros
    if preset == "small_2uav":
        assert collisions > 0  # random moves on a 6x3 grid collide: the penalties agree too


# ---------------------------------------------------------------------- gym seeding
def _gym_trajectory(env: UavNomaGymEnv, seed: int, actions: np.ndarray) -> list:
    out = []
    for episode, seq in enumerate(actions):
        obs, info = env.reset(seed=seed) if episode == 0 else env.reset()
        out.append((obs, info))
        for a in seq:
            out.append(env.step(a))
    return out


def test_gym_seed_determinism() -> None:
    scenario = load_config("paper_2uav").scenario
    t = scenario.episode_length
    actions = np.random.default_rng(5).integers(0, scenario.n_actions, (3, t, scenario.n_uavs))
    a = _gym_trajectory(UavNomaGymEnv(scenario), 7, actions)
    b = _gym_trajectory(UavNomaGymEnv(scenario), 7, actions)
    assert len(a) == 3 * (t + 1)
    assert data_equivalence(a, b, exact=True)
    # Episodes end by truncation at episode_length, never by termination.
    steps = [x for x in a if len(x) == 5]
    assert [x[3] for x in steps] == ([False] * (t - 1) + [True]) * 3
    assert not any(x[2] for x in steps)
    # The later episodes continue the stream: they are not replays of the first.
    assert not data_equivalence(a[: t + 1], a[t + 1 : 2 * (t + 1)])
    c = _gym_trajectory(UavNomaGymEnv(scenario), 8, actions)
    assert not data_equivalence(a, c)


def test_gym_same_seed_same_episode_in_one_env() -> None:
    env = UavNomaGymEnv("small_2uav")
    actions = np.random.default_rng(1).integers(0, 4, (1, 20, 2))
    first = _gym_trajectory(env, 3, actions)
    env.reset()
    again = _gym_trajectory(env, 3, actions)
    assert data_equivalence(first, again, exact=True)


# ---------------------------------------------------------------------- masked moves
def test_gym_masked_move_stays_in_place() -> None:
    env = UavNomaGymEnv("paper_2uav", start_cells=[[1, 1], [5, 5]])
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, 4, 4])
    np.testing.assert_array_equal(info["action_mask"][0], [0, 1, 1, 0])  # no left, no down
    assert info["action_mask"].dtype == np.int8
    obs, _, _, _, info = env.step(np.array([G.LEFT, G.RIGHT]))
    np.testing.assert_array_equal(info["positions"], [[1, 1], [6, 5]])
    np.testing.assert_array_equal(obs, [0, 0, 5, 4])
    np.testing.assert_array_equal(info["invalid_move"], [True, False])
    obs, _, _, _, info = env.step(np.array([G.UP, G.DOWN]))
    np.testing.assert_array_equal(info["positions"], [[1, 2], [6, 4]])
    assert not info["invalid_move"].any()


def test_gym_strict_masked_move_raises() -> None:
    env = UavNomaGymEnv("paper_2uav", strict=True, start_cells=[[5, 5], [20, 10]])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"UAV 1"):
        env.step(np.array([G.LEFT, G.UP]))
    # Nothing moved and the slot did not advance; a legal move still works.
    _, _, _, _, info = env.step(np.array([G.LEFT, G.LEFT]))
    np.testing.assert_array_equal(info["positions"], [[4, 5], [19, 10]])
    assert info["slot"] == 1


def test_pettingzoo_masked_move_and_strict() -> None:
    env = UavNomaParallelEnv("paper_2uav", start_cells=[[1, 1], [5, 5]])
    _, infos = env.reset(seed=0)
    np.testing.assert_array_equal(infos["uav_0"]["action_mask"], [0, 1, 1, 0])
    _, _, _, _, infos = env.step({"uav_0": G.DOWN, "uav_1": G.UP})
    assert infos["uav_0"]["invalid_move"] and not infos["uav_1"]["invalid_move"]
    np.testing.assert_array_equal(infos["uav_0"]["position"], [1, 1])
    strict = UavNomaParallelEnv("paper_2uav", strict=True, start_cells=[[1, 1], [5, 5]])
    strict.reset()
    with pytest.raises(ValueError, match=r"UAV 0"):
        strict.step({"uav_0": G.LEFT, "uav_1": G.UP})


# ---------------------------------------------------------------------- options and render
def test_reset_options_start_cells_for_one_episode() -> None:
    env = UavNomaGymEnv("paper_2uav", start_cells=[[20, 5], [20, 6]])
    obs, _ = env.reset(options={"start_cells": [[3, 4], [7, 8]]})
    np.testing.assert_array_equal(obs, [2, 3, 6, 7])
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, [19, 4, 19, 5])
    for bad in ([[0, 1], [2, 2]], [[3, 3], [3, 3]], [[1, 1]]):
        with pytest.raises(ValueError, match="start_cells"):
            env.reset(options={"start_cells": bad})


def test_gym_replayed_users_repeat_every_episode() -> None:
    scenario = load_config("small_2uav").scenario
    draws = draw_user_sequence(scenario, scenario.episode_length, seed=4)
    env = UavNomaGymEnv(scenario)
    seen = []
    for episode in range(2):
        env.reset(seed=episode, options={"user_draws": draws} if episode == 0 else None)
        seen.append([env.step(np.array([G.UP, G.DOWN]))[4]["users"] for _ in range(3)])
    np.testing.assert_array_equal(np.stack(seen[0]), draws[:3].numpy())
    np.testing.assert_array_equal(np.stack(seen[1]), draws[:3].numpy())


def test_gym_render_ansi() -> None:
    env = UavNomaGymEnv("small_2uav", render_mode="ansi", start_cells=[[6, 1], [6, 3]])
    env.reset(seed=0)
    lines = env.render().splitlines()
    assert len(lines) == 1 + 3 and all(len(row) == 6 for row in lines[1:])
    assert lines[1][5] == "1" and lines[3][5] == "0"  # top row is y = 3
    assert lines[2][0] == "o" and lines[2][4] == "o"  # the two candidate user cells
    with pytest.raises(ValueError, match="render_mode"):
        UavNomaGymEnv("small_2uav", render_mode="human")


# ---------------------------------------------------------------------- one action rule
FACES = ["torchrl", "gym", "pettingzoo"]
FACE_NAMES = {"torchrl": "UavNomaEnv", "gym": "UavNomaGymEnv", "pettingzoo": "UavNomaParallelEnv"}


class _Face:
    """One face on tiny_2uav (A = 4), UAV 0 at (1, 1) and UAV 1 at (3, 3), stepped in its form."""

    def __init__(self, face: str, strict: bool = False) -> None:
        start = [[1, 1], [3, 3]]
        self.face = face
        if face == "torchrl":
            self.env = UavNomaEnv("tiny_2uav", batch_size=1, start_cells=start, strict=strict)
            self.td = self.env.reset()
        elif face == "gym":
            self.env = UavNomaGymEnv("tiny_2uav", start_cells=start, strict=strict)
            self.env.reset(seed=0)
        else:
            self.env = UavNomaParallelEnv("tiny_2uav", start_cells=start, strict=strict)
            self.env.reset(seed=0)
        self.sim = self.env.sim

    def step(self, value) -> list[bool]:
        """Step with ``value`` (the face's whole action argument); the invalid-move flags."""
        if self.face == "torchrl":
            self.td["agents", "action"] = value
            return self.env.step(self.td)["next", "agents", "info", "invalid_move"][0].tolist()
        if self.face == "gym":
            return self.env.step(value)[4]["invalid_move"].tolist()
        infos = self.env.step(value)[4]
        return [infos[a]["invalid_move"] for a in self.env.possible_agents]

    def joint(self, first, second):
        """The face's form of "UAV 0 plays ``first``, UAV 1 plays ``second``"."""
        if self.face == "torchrl":
            return torch.tensor([[first, second]])
        if self.face == "gym":
            return np.array([first, second])
        return {"uav_0": first, "uav_1": second}


@pytest.mark.parametrize("face", FACES)
@pytest.mark.parametrize(
    ("first", "second", "shown"),
    [
        (0.5, 1.0, "0.5"),  # a float: once silently floored to 0 by two faces
        (2.0, 1.0, "2."),  # an integral float is refused too: no face casts actions
        (True, True, "True"),  # a bool is not a move number
        (4, 1, "= 4 is not a move"),  # A = 4: out of range
        (-1, 1, "= -1 is not a move"),
    ],
)
def test_every_face_refuses_the_same_bad_actions(face, first, second, shown):
    f = _Face(face)
    with pytest.raises(ActionError) as err:
        f.step(f.joint(first, second))
    msg = str(err.value)
    assert msg.startswith(FACE_NAMES[face] + ".step: ")
    assert shown in msg and "in 0..3 (0 left, 1 up, 2 right, 3 down)" in msg
    assert isinstance(err.value, ValueError) and isinstance(err.value, UserError)
    # Nothing moved and the slot did not advance; a legal step still works.
    assert f.sim.positions()[0].tolist() == [[1, 1], [3, 3]] and f.sim.slot.tolist() == [0]
    assert f.step(f.joint(G.RIGHT, G.UP)) == [False, False]
    assert f.sim.positions()[0].tolist() == [[2, 1], [3, 4]]


@pytest.mark.parametrize("face", FACES)
def test_every_face_refuses_a_wrong_shape_and_takes_any_integer_type(face):
    f = _Face(face)
    bad = {
        "torchrl": torch.tensor([[[G.RIGHT], [G.UP]]]),  # [B, N, 1]
        "gym": np.array([G.RIGHT, G.UP, G.UP]),
        "pettingzoo": {"uav_0": np.array([G.RIGHT]), "uav_1": G.UP},
    }[face]
    with pytest.raises(ActionError, match=r"has shape \[(1, 2, 1|3|1)\]: expected") as err:
        f.step(bad)
    assert str(err.value).startswith(FACE_NAMES[face] + ".step: ")
    assert f.sim.slot.tolist() == [0]
    # The rule refuses non-integers only: every integer type and container is a move.
    forms = {
        "torchrl": [torch.tensor([[2, 1]], dtype=torch.int32), torch.tensor([[0, 3]])],
        "gym": [np.array([2, 1], dtype=np.uint8), (G.LEFT, G.DOWN)],
        "pettingzoo": [
            {"uav_0": np.int32(G.RIGHT), "uav_1": torch.tensor(G.UP)},
            {"uav_0": G.LEFT, "uav_1": np.array(G.DOWN)},
        ],
    }[face]
    f.step(forms[0])
    assert f.sim.positions()[0].tolist() == [[2, 1], [3, 4]]
    f.step(forms[1])
    assert f.sim.positions()[0].tolist() == [[1, 1], [3, 3]]


@pytest.mark.parametrize("face", FACES)
def test_every_face_leaves_a_masked_move_in_place_or_refuses_it_strictly(face):
    f = _Face(face)
    assert f.step(f.joint(G.LEFT, G.UP)) == [True, False]  # (1, 1) has no left
    assert f.sim.positions()[0].tolist() == [[1, 1], [3, 4]]
    strict = _Face(face, strict=True)
    with pytest.raises(ActionError, match=r"strict mode: batch row 0, UAV 0 at cell \(1, 1\)") as e:
        strict.step(strict.joint(G.DOWN, G.UP))
    assert str(e.value).startswith(FACE_NAMES[face] + ".step: ")
    assert strict.sim.positions()[0].tolist() == [[1, 1], [3, 3]]


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (np.array([2**64 - 1, 0], dtype=np.uint64), r"x\[0\] = 18446744073709551615 is not a"),
        ([1, [2]], r"x=\[1, \[2\]\] is not made of integers"),
        ("ab", "x='ab' is not made of integers"),
        (None, "x=None is not made of integers"),
        ([1, np.True_], "is not made of integers"),
        (torch.tensor([1 + 1j, 0]), "is a torch.complex64 tensor"),
    ],
)
def test_check_actions_names_odd_values(value, match):
    with pytest.raises(ActionError, match=match):
        check_actions(value, (2,), 4, "x")


_ONE_MOVE = st.one_of(
    st.integers(-(2**70), 2**70),
    st.integers(-3, 8).map(np.int64),
    st.integers(0, 8).map(np.uint8),
    st.booleans(),
    st.just(np.True_),
    st.floats(allow_nan=True),
    st.text(max_size=2),
    st.none(),
    st.lists(st.integers(0, 3), max_size=2),
    st.integers(0, 3).map(lambda v: np.array(v)),
)


@given(_ONE_MOVE)
def test_one_agents_move_is_checked_by_the_action_rule(value):
    # check_move (the PettingZoo face's per-agent check) takes in-range integers without an
    # array; it must accept and refuse exactly what check_actions_numpy does, with its message.
    try:
        expected = int(check_actions_numpy(value, (), 4, "x"))
    except ActionError as err:
        with pytest.raises(ActionError) as got:
            check_move(value, 4, "x")
        assert str(got.value) == str(err)
    else:
        assert check_move(value, 4, "x") == expected


@given(st.lists(_ONE_MOVE, min_size=1, max_size=8))
def test_several_agents_moves_are_taken_at_once_only_when_each_would_be(values):
    # plain_moves (the PettingZoo face's one-pass check) returns the moves exactly when
    # check_move accepts every value and gives the same ints; else the face checks each alone.
    moves = plain_moves(values, 4)
    try:
        expected = [check_move(v, 4, "x") for v in values]
    except ActionError:
        assert moves is None
    else:
        # A value check_move takes by the full check (a 0-d array) leaves it to the fallback.
        assert moves is None or (moves.dtype == np.int64 and moves.tolist() == expected)
        if all(type(v) in (int, np.int64, np.uint8) for v in values):
            assert moves is not None


def test_pettingzoo_refuses_actions_that_are_not_a_dict():
    env = UavNomaParallelEnv("tiny_2uav")
    env.reset(seed=0)
    before = env.sim.get_state()
    with pytest.raises(ActionError, match=r"actions = \[0, 1\] is not a dict: give one move"):
        env.step([0, 1])
    with pytest.raises(ValueError, match=r"missing \['uav_1'\], unknown \['uav_9'\]"):
        env.step({"uav_0": 0, "uav_9": 1})
    assert torch.equal(before["index"], env.sim.get_state()["index"])


# ---------------------------------------------------------------------- the discrete joint action
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("preset", ["tiny_2uav", "n4_uav"])
def test_gym_check_env_with_the_discrete_joint_action_and_every_render_mode(preset):
    # check_env also renders a copy made from env.spec in every mode of metadata["render_modes"].
    env = gymnasium.make("deepnoma/UavNoma-v0", scenario=preset, joint_action="discrete")
    n = load_config(preset).scenario.n_uavs
    assert env.action_space == gymnasium.spaces.Discrete(4**n)
    assert env.unwrapped.metadata["render_modes"] == ["ansi", "rgb_array"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_joint_action_numbering_is_the_joint_tables_one():
    moves = torch.cartesian_prod(*[torch.arange(5)] * 3)  # every joint move of N = 3, A = 5
    joint = joint_actions(moves, 5)
    assert torch.equal(joint, torch.arange(125))  # UAV 0 is the most significant digit
    assert torch.equal(split_joint_actions(joint, 3, 5), moves)
    mask = torch.rand(7, 3, 5, generator=torch.Generator().manual_seed(0)) > 0.4
    assert torch.equal(
        joint_action_mask(mask),
        mask[:, 0, moves[:, 0]] & mask[:, 1, moves[:, 1]] & mask[:, 2, moves[:, 2]],
    )


def test_gym_discrete_joint_action_moves_as_its_digits_say():
    env = UavNomaGymEnv("tiny_2uav", start_cells=[[1, 1], [3, 3]], joint_action="discrete")
    _, info = env.reset(seed=0)
    per_uav = [[0, 1, 1, 0], [1, 1, 1, 1]]  # (1, 1): no left, no down
    expected = np.array([a and b for a in per_uav[0] for b in per_uav[1]], dtype=np.int8)
    np.testing.assert_array_equal(info["action_mask"], expected)
    assert info["action_mask"].dtype == np.int8 and info["action_mask"].shape == (16,)
    np.testing.assert_array_equal(env.action_masks(), expected.astype(bool))
    assert env.action_space.sample(mask=info["action_mask"]) in np.flatnonzero(expected)
    _, _, _, _, info = env.step(4 * G.RIGHT + G.UP)  # UAV 0 right, UAV 1 up
    np.testing.assert_array_equal(info["positions"], [[2, 1], [3, 4]])
    _, _, _, _, info = env.step(np.int64(4 * G.DOWN + G.LEFT))
    np.testing.assert_array_equal(info["positions"], [[2, 1], [2, 4]])
    np.testing.assert_array_equal(info["invalid_move"], [True, False])  # (2, 1) has no down
    # The multi-discrete face masks the same moves, concatenated UAV by UAV.
    md = UavNomaGymEnv("tiny_2uav", start_cells=[[1, 1], [3, 3]])
    md.reset(seed=0)
    np.testing.assert_array_equal(md.action_masks(), np.array(per_uav, dtype=bool).reshape(-1))


@pytest.mark.parametrize(
    ("value", "shown"),
    [(9.0, "9.0"), (True, "True"), (16, "= 16 is not a move"), (-1, "= -1 is not a move")],
)
def test_gym_discrete_joint_action_refuses_bad_actions(value, shown):
    env = UavNomaGymEnv("tiny_2uav", start_cells=[[1, 1], [3, 3]], joint_action="discrete")
    env.reset(seed=0)
    with pytest.raises(ActionError) as err:
        env.step(value)
    msg = str(err.value)
    assert msg.startswith("UavNomaGymEnv.step: action") and shown in msg
    assert "in 0..15 (sum_i a_i * 4^(N-1-i)" in msg
    with pytest.raises(ActionError, match=r"has shape \[2\]: expected an integer in 0..15"):
        env.step([1, 2])
    assert env.sim.slot.tolist() == [0]
    with pytest.raises(ActionError, match=r"x\[1\] = 8 is not a move"):
        check_joint_actions(np.array([1, 8]), (2,), 3, 2, "x")


def test_gym_options_are_refused_with_the_choices():
    with pytest.raises(ConfigError, match=r"joint_action='flat' is not a joint-action form"):
        UavNomaGymEnv("tiny_2uav", joint_action="flat")
    with pytest.raises(ConfigError, match=r"render_mode='human' is not supported.*rgb_array"):
        UavNomaGymEnv("tiny_2uav", render_mode="human")
    many = load_config("tiny_2uav", ["scenario.n_uavs=11", "scenario.test_start=null"]).scenario
    with pytest.raises(ConfigError, match=r"4\^11 = 4194304 joint actions.*multi_discrete"):
        UavNomaGymEnv(many, joint_action="discrete")
    assert UavNomaGymEnv(many).action_space.shape == (11,)  # multi-discrete still fits


# ---------------------------------------------------------------------- rgb_array
TAB10 = {0: [31, 119, 180], 1: [255, 127, 14]}


def _pixel(img: np.ndarray, x: int, y: int, ny: int) -> list[int]:
    """The centre pixel of 1-based cell (x, y) of a 16-pixel-cell image."""
    return img[(ny - y) * 16 + 8, (x - 1) * 16 + 8].tolist()


def test_gym_render_rgb_array_shows_uavs_users_and_who_serves_them():
    env = UavNomaGymEnv("small_2uav", render_mode="rgb_array", start_cells=[[1, 1], [6, 2]])
    _, info = env.reset(seed=0, options={"user_draws": np.ones((20, 2), dtype=bool)})
    img = env.render()
    assert img.shape == (3 * 16, 6 * 16, 3) and img.dtype == np.uint8
    assert _pixel(img, 1, 1, 3) == TAB10[0] and _pixel(img, 6, 2, 3) == TAB10[1]
    assert _pixel(img, 1, 2, 3) == [232] * 3 == _pixel(img, 5, 2, 3)  # no users yet
    assert _pixel(img, 3, 3, 3) == [255] * 3 and img[16, 8].tolist() == [200] * 3  # grid line
    # UAV 0 to (2, 1), UAV 1 to (6, 3): the user at (1, 2) joins UAV 0, the one at (5, 2) UAV 1.
    _, _, _, _, info = env.step(np.array([G.RIGHT, G.UP]))
    np.testing.assert_array_equal(info["assoc"], [0, 1])
    img = env.render()
    assert _pixel(img, 1, 2, 3) == [(c + 255) // 2 for c in TAB10[0]]
    assert _pixel(img, 5, 2, 3) == [(c + 255) // 2 for c in TAB10[1]]
    assert _pixel(img, 2, 1, 3) == TAB10[0] and _pixel(img, 6, 3, 3) == TAB10[1]
    assert _pixel(img, 1, 1, 3) == [255] * 3  # the cell UAV 0 left
    # Two UAVs in one cell are drawn black.
    env.reset(options={"start_cells": [[2, 1], [4, 1]]})
    env.step(np.array([G.RIGHT, G.LEFT]))
    assert _pixel(env.render(), 3, 1, 3) == [0, 0, 0]


# ---------------------------------------------------------------------- one seed rule
def _seeders():
    """Every way a face takes a seed, each a function of the seed."""
    from deepnoma.envs import NomaSimulator, UavNomaVectorEnv

    scenario = load_config("tiny_2uav").scenario
    return {
        "UavNomaEnv(seed=...)": lambda s: UavNomaEnv("tiny_2uav", seed=s),
        "UavNomaEnv.set_seed": lambda s: UavNomaEnv("tiny_2uav").set_seed(s),
        "UavNomaGymEnv.reset": lambda s: UavNomaGymEnv("tiny_2uav").reset(seed=s),
        "UavNomaVectorEnv.reset": lambda s: UavNomaVectorEnv(2, "tiny_2uav").reset(seed=s),
        "UavNomaParallelEnv.reset": lambda s: UavNomaParallelEnv("tiny_2uav").reset(seed=s),
        "NomaSimulator.seed": lambda s: NomaSimulator(scenario, batch_size=1).seed(s),
    }


@pytest.mark.parametrize("face", list(_seeders()))
@pytest.mark.parametrize(
    ("seed", "shown"),
    [
        (True, "seed=True (bool) is not a seed"),
        (1.5, "seed=1.5 (float) is not a seed"),
        (2.0, "seed=2.0 (float) is not a seed"),  # no face casts a seed
        ("7", "seed='7' (str) is not a seed"),
        (np.float64(3.0), "(float64) is not a seed"),
        (-1, "seed=-1 is out of range"),
        (2**63, "seed=9223372036854775808 is out of range"),
        (2**70, "seed=1180591620717411303424 is out of range"),
    ],
)
def test_every_face_refuses_the_same_bad_seeds(face, seed, shown):
    with pytest.raises(ConfigError) as err:
        _seeders()[face](seed)
    msg = str(err.value)
    assert msg.startswith(f"{face}: ") and shown in msg, msg
    assert "give a whole number in 0..9223372036854775807 (2^63 - 1)" in msg
    assert isinstance(err.value, ValueError) and isinstance(err.value, UserError)


@pytest.mark.parametrize("face", list(_seeders()))
def test_every_face_takes_the_same_good_seeds(face):
    for seed in (0, np.int64(5), np.uint8(7), 2**63 - 1):
        _seeders()[face](seed)


def test_equal_seeds_are_equal_episodes_on_every_face_whatever_their_integer_type():
    a, b = UavNomaGymEnv("tiny_2uav"), UavNomaGymEnv("tiny_2uav")
    assert np.array_equal(a.reset(seed=2**63 - 1)[0], b.reset(seed=np.int64(2**63 - 1))[0])
    pz = UavNomaParallelEnv("tiny_2uav")
    first = pz.reset(seed=3)[0]
    assert all(np.array_equal(first[k], v) for k, v in pz.reset(seed=np.int32(3))[0].items())


# ---------------------------------------------------------------------- one step-after-done rule
def test_every_face_refuses_a_step_after_the_episode_ended():
    from deepnoma.envs import UavNomaVectorEnv
    from deepnoma.errors import EpisodeEndedError

    t = load_config("tiny_2uav").scenario.episode_length
    gym_env = UavNomaGymEnv("tiny_2uav")
    gym_env.reset(seed=0)
    pz = UavNomaParallelEnv("tiny_2uav")
    pz.reset(seed=0)
    stay = {"uav_0": G.RIGHT, "uav_1": G.LEFT}
    for slot in range(t):
        truncated = gym_env.step(np.array([G.RIGHT, G.LEFT]))[3]
        pz_truncated = pz.step(stay)[3]
        assert truncated is (slot == t - 1) and pz_truncated["uav_0"] is (slot == t - 1)
    for step, name in (
        (lambda: gym_env.step(np.array([0, 0])), "UavNomaGymEnv"),
        (lambda: pz.step(stay), "UavNomaParallelEnv"),
    ):
        with pytest.raises(EpisodeEndedError) as err:
            step()
        assert str(err.value) == (
            f"{name}.step: the episode ended at slot {t} (truncated) and was not reset; call "
            "reset() before stepping again"
        )
        assert isinstance(err.value, RuntimeError) and isinstance(err.value, UserError)
    assert gym_env.sim.slot.tolist() == [t]  # nothing moved
    gym_env.reset()
    gym_env.step(np.array([0, 0]))  # a reset starts the next episode
    with pytest.raises(EpisodeEndedError, match=r"no live agents \(reset\(\) was not called\)"):
        UavNomaParallelEnv("tiny_2uav").step(stay)
    # TorchRL: step() of an ended copy is refused; step_and_maybe_reset (collectors, rollout)
    # resets the ended copies, so episodes follow each other.
    env = UavNomaEnv("tiny_2uav", batch_size=3)
    td = env.reset()
    td["agents", "action"] = torch.zeros(3, 2, dtype=torch.long)
    for _ in range(t):
        td = env.step(td)["next"].clone()
        td["agents", "action"] = torch.zeros(3, 2, dtype=torch.long)
    assert td["done"].all()
    with pytest.raises(EpisodeEndedError) as err:
        env.step(td)
    assert str(err.value).startswith(
        f"UavNomaEnv.step: the episode of copies [0, 1, 2] ended at slot {t} (truncated) and was "
        'not reset; reset them (reset(), or a "_reset" mask) or step with step_and_maybe_reset'
    )
    reset = env.reset(td.set("_reset", torch.tensor([[True], [False], [False]])))
    with pytest.raises(EpisodeEndedError, match=r"of copies \[1, 2\] ended"):
        env.step(reset.set(("agents", "action"), torch.zeros(3, 2, dtype=torch.long)))
    rolled = env.rollout(3 * t, break_when_any_done=False)  # resets as it goes
    assert rolled["next", "done"].sum().item() == 3 * 3
    # Gymnasium's vector env: DISABLED autoreset refuses, NEXT_STEP resets the ended copies.
    for mode in ("Disabled", "NextStep"):
        vec = UavNomaVectorEnv(2, "tiny_2uav", autoreset_mode=mode)
        vec.reset(seed=0)
        for _ in range(t):
            vec.step(np.zeros((2, 2), dtype=np.int64))
        if mode == "Disabled":
            with pytest.raises(EpisodeEndedError, match=r"UavNomaVectorEnv.step: the episode"):
                vec.step(np.zeros((2, 2), dtype=np.int64))
            vec.reset(options={"reset_mask": np.array([True, True])})
        assert not vec.step(np.zeros((2, 2), dtype=np.int64))[3].any()


def test_a_simulator_knows_which_copies_ended_whatever_set_its_slots():
    from deepnoma.envs import NomaSimulator

    sim = NomaSimulator(load_config("tiny_2uav").scenario, batch_size=3)
    t = sim.episode_length
    assert sim.ended() is None
    sim.slot = torch.tensor([t, 0, t])  # set from outside: read when asked
    assert sim.ended().tolist() == [True, False, True]
    assert sim.ended(torch.tensor([False, True, True])).tolist() == [False, False, True]
    sim.reset(torch.tensor([True, False, False]))
    assert sim.ended().tolist() == [False, False, True]
    sim.reset()
    assert sim.ended() is None
    for _ in range(t - 1):
        sim.step(torch.zeros(3, 2, dtype=torch.long))
    assert sim.ended() is None
    sim.step(torch.zeros(3, 2, dtype=torch.long))
    assert sim.ended().all()


# ---------------------------------------------------------------------- start cells are integers
@pytest.mark.parametrize("cells", [[[1.5, 1], [3, 3]], [[1.0, 1], [3, 3]], [[True, 1], [3, 3]]])
def test_every_face_refuses_start_cells_that_are_not_integers(cells):
    from deepnoma.envs import UavNomaVectorEnv

    shown = r"is not made of integers: give \[N, 2\] 1-based integer cells"
    for make in (
        lambda: UavNomaEnv("tiny_2uav", start_cells=cells),
        lambda: UavNomaGymEnv("tiny_2uav", start_cells=cells),
        lambda: UavNomaParallelEnv("tiny_2uav", start_cells=cells),
        lambda: UavNomaVectorEnv(2, "tiny_2uav", start_cells=cells),
        lambda: UavNomaEnv("tiny_2uav", start_cells=torch.tensor(cells, dtype=torch.float32)),
    ):
        with pytest.raises(ConfigError, match=shown):
            make()
    with pytest.raises(ConfigError, match=shown):
        UavNomaGymEnv("tiny_2uav").reset(options={"start_cells": cells})
    with pytest.raises(ConfigError, match=shown):
        UavNomaParallelEnv("tiny_2uav").reset(options={"start_cells": np.array(cells, float)})
    env = UavNomaGymEnv("tiny_2uav", start_cells=np.array([[1, 1], [3, 3]], dtype=np.int32))
    assert env.reset(seed=0)[1]["positions"].tolist() == [[1, 1], [3, 3]]
