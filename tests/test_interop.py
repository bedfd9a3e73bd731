"""Other libraries' own code on deepnoma's faces: SB3, sb3-contrib, Gymnasium and TorchRL."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3 import DQN
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from torchrl.envs import GymEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType, check_env_specs

from deepnoma.config import load_config
from deepnoma.envs import (
    ENV_ID,
    ActionError,
    UavNomaEnv,
    UavNomaGymEnv,
    UavNomaParallelEnv,
    UavNomaVectorEnv,
    draw_user_sequence,
    joint_action_mask,
    mask_gym_actions,
    split_joint_actions,
)
from deepnoma.errors import ConfigError

torch.set_num_threads(1)

TINY = {"scenario": "tiny_2uav"}


# ---------------------------------------------------------------------- Gymnasium registration
def test_gym_make_and_make_vec_work_in_a_fresh_interpreter_without_importing_deepnoma():
    # Gymnasium 1.x has no plugin entry points: "module:id" is its way to register on demand.
    code = (
        "import sys, gymnasium\n"
        "env = gymnasium.make('deepnoma.envs:deepnoma/UavNoma-v0', scenario='tiny_2uav')\n"
        "obs, info = env.reset(seed=0)\n"
        "vec = gymnasium.make_vec('deepnoma.envs:deepnoma/UavNoma-v0', num_envs=3,\n"
        "    vectorization_mode='vector_entry_point', scenario='tiny_2uav')\n"
        "obs3, _ = vec.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, type(vec.unwrapped).__name__, obs.shape, obs3.shape)\n"
    )
    prelude = "import sys\nassert not any(m.startswith('deepnoma') for m in sys.modules)\n"
    out = subprocess.run(
        [sys.executable, "-c", prelude + code], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["UavNomaGymEnv", "UavNomaVectorEnv", "(4,)", "(3,", "4)"]


# ---------------------------------------------------------------------- stable-baselines3
@pytest.mark.parametrize("joint_action", ["multi_discrete", "discrete"])
def test_sb3_check_env_passes_without_warnings(joint_action):
    env = UavNomaGymEnv("tiny_2uav", render_mode="rgb_array", joint_action=joint_action)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env)


def test_sb3_make_vec_env_and_dqn_on_the_discrete_joint_action():
    # make_vec_env asks for render_mode="rgb_array"; DQN takes a Discrete action space only.
    kwargs = {**TINY, "joint_action": "discrete"}
    vec = make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs=kwargs)
    assert vec.render_mode == "rgb_array" and vec.action_space == gymnasium.spaces.Discrete(16)
    model = DQN(
        "MlpPolicy", vec, learning_starts=50, buffer_size=1_000, train_freq=4, seed=0, device="cpu"
    )
    model.learn(300)
    assert model.q_net(torch.as_tensor(vec.reset())).shape == (2, 16)
    # Every transition DQN stored moved the UAVs as its joint action, decoded UAV 0 first, says
    # (a move off the 5x5 grid leaves the UAV in place).
    rb = model.replay_buffer
    obs, nxt = rb.observations[: rb.pos], rb.next_observations[: rb.pos]  # [T, 2 envs, 4]
    actions = torch.as_tensor(rb.actions[: rb.pos, :, 0])
    moves = split_joint_actions(actions, 2, 4).numpy()
    assert rb.pos >= 150 and all(set(moves[..., i].flatten()) == {0, 1, 2, 3} for i in (0, 1))
    step = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]])[moves].reshape(*moves.shape[:2], 4)
    np.testing.assert_array_equal(nxt, np.clip(obs + step, 0, 4))
    frames = vec.get_images()
    assert len(frames) == 2 and frames[0].shape == (80, 80, 3) and frames[0].dtype == np.uint8


@pytest.mark.parametrize(("joint_action", "width"), [("multi_discrete", 8), ("discrete", 16)])
def test_maskable_ppo_never_picks_a_masked_move(joint_action, width):
    # strict=True: a masked move raises ActionError, so every action sampled while learning and
    # predicting is one the mask allows.
    kwargs = {**TINY, "joint_action": joint_action, "strict": True}
    vec = make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs=kwargs)
    model = MaskablePPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    model.learn(256)
    obs = vec.reset()
    for _ in range(60):
        masks = get_action_masks(vec)
        assert masks.shape == (2, width) and masks.dtype == bool
        action, _ = model.predict(obs, action_masks=masks)
        obs, _, _, _ = vec.step(action)
    # The masks do matter: without them the same policy soon picks a masked move.
    vec.reset()
    with pytest.raises(ActionError, match="strict mode"):
        for _ in range(60):
            action, _ = model.predict(obs)
            obs, _, _, _ = vec.step(action)


# ---------------------------------------------------------------------- TorchRL's GymEnv
@pytest.mark.parametrize("joint_action", ["multi_discrete", "discrete"])
@pytest.mark.parametrize("categorical", [True, False])
def test_torchrl_gymenv_rollout_respects_the_action_mask(joint_action, categorical):
    kwargs = {**TINY, "joint_action": joint_action, "strict": True}
    plain = GymEnv(ENV_ID, categorical_action_encoding=categorical, **kwargs)
    assert "action_mask" not in plain.observation_spec.keys()
    with pytest.raises(ActionError, match="strict mode"):
        plain.rollout(100, break_when_any_done=False)  # random actions, blind to the mask

    env = mask_gym_actions(GymEnv(ENV_ID, categorical_action_encoding=categorical, **kwargs))
    check_env_specs(env)
    td = env.rollout(100, break_when_any_done=False)  # strict: a masked move would raise

    def index(x: torch.Tensor, groups: int) -> torch.Tensor:  # one-hot groups to indices
        return x.view(100, groups) if categorical else x.view(100, groups, -1).int().argmax(-1)

    discrete = joint_action == "discrete"
    action = index(td["action"], 1 if discrete else 2)
    x, y = (index(td["observation"], 4).view(100, 2, 2) + 1).unbind(-1)
    # The moves that stay on the 5x5 grid from each UAV's cell: left, up, right, down.
    allowed = torch.stack([x > 1, y < 5, x < 5, y > 1], -1)  # [100, 2, 4]
    if discrete:
        assert torch.equal(td["action_mask"], joint_action_mask(allowed))
        moves = split_joint_actions(action[:, 0], 2, 4)
    else:
        assert torch.equal(td["action_mask"].view(100, 2, 4), allowed)
        moves = action
    assert allowed.gather(-1, moves.unsqueeze(-1)).all()
    assert set(moves.flatten().tolist()) == {0, 1, 2, 3}  # the rollout used every move


# ---------------------------------------------------------------------- the "info" convention
@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested using version")
def test_agents_group_keeps_extras_under_info_as_torchrl_wrappers_do():
    ours = UavNomaEnv("tiny_2uav").observation_spec["agents"]
    wrapped = PettingZooWrapper(
        UavNomaParallelEnv("tiny_2uav"),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
        use_mask=True,
    )
    theirs = wrapped.observation_spec["agents"]
    # What a multi-agent consumer (BenchMARL, TorchRL's examples) feeds to its models: every key
    # of the group but the mask and the info, here the observation alone.
    model_inputs = set(ours.keys()) - {"action_mask", "info"}
    assert model_inputs == {"observation"}
    assert set(theirs.keys()) - {"mask", "action_mask", "info"} == model_inputs
    assert set(theirs["info"].keys()) <= set(ours["info"].keys())
    td = UavNomaEnv("tiny_2uav").rollout(3)
    assert td["next", "agents", "info", "cell_index"].shape == (1, 3, 2)  # [B, T, N]


# ---------------------------------------------------------------------- the vector entry point
def _vector_pair(mode: AutoresetMode, joint_action: str, n: int = 3):
    """Our vector env and Gymnasium's SyncVectorEnv of the single env, with no randomness left."""
    kwargs = {
        "scenario": "small_2uav",
        "start_cells": [[6, 1], [6, 3]],
        "joint_action": joint_action,
    }
    ours = gymnasium.make_vec(
        ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    sync = gymnasium.make_vec(
        ENV_ID,
        num_envs=n,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **kwargs,
    )
    return ours, sync


@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("joint_action", ["multi_discrete", "discrete"])
def test_vector_entry_point_steps_as_gymnasiums_sync_vector_env(mode, joint_action):
    ours, sync = _vector_pair(mode, joint_action)
    assert isinstance(ours.unwrapped, UavNomaVectorEnv)
    assert ours.metadata["autoreset_mode"] == mode == sync.metadata["autoreset_mode"]
    assert ours.observation_space == sync.observation_space
    assert ours.action_space == sync.action_space
    scenario = load_config("small_2uav").scenario
    draws = draw_user_sequence(scenario, scenario.episode_length, seed=2).numpy()
    a = ours.reset(seed=0, options={"user_draws": draws})
    b = sync.reset(seed=0, options={"user_draws": draws})
    assert data_equivalence(a, b, exact=True)
    rng = np.random.default_rng(0)
    ends = []
    for step in range(2 * scenario.episode_length + 8):
        masks = ours.unwrapped.action_masks()
        assert masks.shape == (3, 16 if joint_action == "discrete" else 8)
        if joint_action == "discrete":
            action = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
        else:
            per_uav = masks.reshape(3, 2, 4)
            action = np.array([[rng.choice(np.flatnonzero(u)) for u in m] for m in per_uav])
        x, y = ours.step(action), sync.step(action)
        assert data_equivalence(x, y, exact=True), step
        if x[3].any():
            ends.append(tuple(np.flatnonzero(x[3]).tolist()))
        # Copy 1 starts over mid-episode, so that the copies end (and autoreset) apart; with
        # autoreset disabled the finished copies are reset by hand, as Gymnasium expects.
        reset = np.array([False, step == 4, False])
        if mode == AutoresetMode.DISABLED:
            reset |= x[3]
        if reset.any():
            x, y = (
                ours.reset(options={"reset_mask": reset}),
                sync.reset(options={"reset_mask": reset}),
            )
            assert data_equivalence(x, y, exact=True), step
    assert ends[:2] == [(0, 2), (1,)]  # the episodes ended apart, and were compared past the ends


def test_gymnasium_episode_statistics_over_the_vector_env():
    envs = RecordEpisodeStatistics(
        gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", **TINY)
    )
    _, info = envs.reset(seed=3)
    t = load_config("tiny_2uav").scenario.episode_length
    total = np.zeros(4)
    for step in range(t):
        mask = joint_action_mask(torch.as_tensor(info["action_mask"]).bool())
        joint = torch.multinomial(mask.double(), 1).squeeze(-1)
        action = split_joint_actions(joint, 2, 4).numpy()
        _, reward, terminated, truncated, info = envs.step(action)
        total += reward
        assert not terminated.any() and truncated.all() == (step == t - 1)
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-12)
    np.testing.assert_array_equal(info["episode"]["l"], [t] * 4)
    _, reward, _, truncated, info = envs.step(action)  # next-step autoreset: a fresh start
    assert (reward == 0).all() and not truncated.any() and (info["slot"] == 0).all()


def test_vector_env_seeds_and_refuses_bad_options():
    def batch(seed, seeding="shared", n=4):
        env = UavNomaVectorEnv(n, "small_2uav", seeding=seeding)
        obs, _ = env.reset(seed=seed)
        steps = [env.step(np.full((n, 2), 2)) for _ in range(5)]
        return env, (obs, steps)

    assert data_equivalence(batch(7)[1], batch(7)[1], exact=True)
    assert not data_equivalence(batch(7)[1], batch(8)[1])
    env, whole = batch(7, "per_copy")
    for b in (0, 3):  # per copy, copy b is a one-copy env seeded copy_seeds[b]
        one = batch(int(env.sim.copy_seeds[b]), "per_copy", n=1)[1]
        assert data_equivalence(whole[0][b], one[0][0], exact=True)
        for s, s1 in zip(whole[1], one[1], strict=True):
            assert data_equivalence(s[1][b], s1[1][0], exact=True)
    with pytest.raises(ConfigError, match="num_envs=0 must be a positive integer"):
        UavNomaVectorEnv(0, "tiny_2uav")
    with pytest.raises(ConfigError, match="autoreset_mode='Later'"):
        UavNomaVectorEnv(2, "tiny_2uav", autoreset_mode="Later")
    with pytest.raises(ConfigError, match="render_mode='rgb_array'"):
        UavNomaVectorEnv(2, "tiny_2uav", render_mode="rgb_array")
    with pytest.raises(ConfigError, match=r"seed=\[1, 2\] \(list\) is not a seed"):
        UavNomaVectorEnv(2, "tiny_2uav").reset(seed=[1, 2])
    with pytest.raises(ConfigError, match=r"reset_mask'\] must be a bool array of shape \[2\]"):
        UavNomaVectorEnv(2, "tiny_2uav").reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ActionError, match=r"UavNomaVectorEnv.step: actions has shape \[2\]"):
        UavNomaVectorEnv(2, "tiny_2uav").step(np.array([1, 2]))
