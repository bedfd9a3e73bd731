"""The lean key set: its keys hold the full set's values bit for bit and learn the same."""

import pytest
import torch
from tensordict import NonTensorData, TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from deepnoma.agents import AGENTS, make_agent
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.torchrl_env import FULL_KEYS, LEAN_KEYS, resolve_keys
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.training.trainer import LOGGED_KEYS as LOGGED
from deepnoma.training.trainer import time_major_buffer, training_keys

# What a collector batch carries besides the observation keys: the action, rewards and flags.
_ALWAYS = {
    ("agents", "action"),
    ("done",),
    ("terminated",),
    ("truncated",),
    ("next", "reward"),
    ("next", "agents", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
}


def _leaves(td: TensorDictBase) -> dict[tuple[str, ...], torch.Tensor]:
    return {(k,) if isinstance(k, str) else k: v for k, v in td.items(True, True)}


def _bits(t: torch.Tensor) -> torch.Tensor:
    """The tensor's bits as integers (``torch.equal`` calls -0.0 and 0.0 equal)."""
    if t.is_floating_point():
        return t.view({2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()])
    return t


def assert_same_bits(lean: TensorDictBase, full: TensorDictBase, what: str) -> None:
    """Every leaf of ``lean`` is in ``full`` with the same dtype, shape and bits."""
    ref = _leaves(full)
    for key, value in _leaves(lean).items():
        assert key in ref, (what, key)
        assert value.dtype == ref[key].dtype and value.shape == ref[key].shape, (what, key)
        assert torch.equal(_bits(value), _bits(ref[key])), (what, key)


def _collector(env: UavNomaEnv, policy, frames: int, same_td: bool = False) -> Collector:
    # The trainer's configuration (deepnoma/training/trainer.py); return_same_td=True yields
    # the collector's own buffer instead of a copy of it.
    return Collector(
        env,
        policy,
        frames_per_batch=frames,
        total_frames=-1,
        track_traj_ids=False,
        auto_register_policy_transforms=False,
        return_same_td=same_td,
    )


@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
@pytest.mark.parametrize("seeding", ["shared", "per_copy"])
def test_lean_collector_batches_equal_the_full_ones_bit_for_bit(preset, seeding):
    b, t, batches = 16, 50, 6  # 300 slots: 7 episodes of paper_2uav, 3 of n4_uav
    full_env = UavNomaEnv(preset, batch_size=b, seed=5, seeding=seeding)
    lean_env = UavNomaEnv(preset, batch_size=b, seed=5, seeding=seeding, keys="lean")
    full = iter(_collector(full_env, MaskedRandomPolicy(3), b * t))
    lean = iter(_collector(lean_env, MaskedRandomPolicy(3), b * t))
    expected = set(LEAN_KEYS) | {("next", *k) for k in LEAN_KEYS} | _ALWAYS
    resets = 0
    for i in range(batches):
        f, s = next(full), next(lean)
        assert set(_leaves(s)) == expected
        assert_same_bits(s, f, f"{preset} {seeding} batch {i}")
        resets += int(f["next", "done"].sum())
    assert resets >= 2 * b  # the comparison crossed episode ends and their resets


@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
def test_lean_steps_and_resets_equal_the_full_ones(preset):
    full_env = UavNomaEnv(preset, batch_size=8, seed=2, keys="full")
    lean_env = UavNomaEnv(preset, batch_size=8, seed=2, keys="lean")
    policy = MaskedRandomPolicy(1)
    f, s = full_env.reset(), lean_env.reset()
    assert_same_bits(s, f, "reset")
    for step in range(2 * full_env.sim.episode_length + 3):
        action = policy(f.copy()).get(("agents", "action"))
        f.set(("agents", "action"), action)
        s.set(("agents", "action"), action.clone())
        f_out, f = full_env.step_and_maybe_reset(f)
        s_out, s = lean_env.step_and_maybe_reset(s)
        assert_same_bits(s_out, f_out, f"step {step}")
        assert_same_bits(s, f, f"after step {step}")


def _train(
    name: str, keys: str, batches: int, same_td: bool = False, slot_major: bool = False
) -> dict[str, torch.Tensor]:
    cfg = load_config("paper_2uav", [f"agent={name}"])
    torch.manual_seed(11)
    env = UavNomaEnv(cfg.scenario, batch_size=64, seed=7, keys=keys)
    agent = make_agent(cfg, env.sim, seed=9)
    (generator,) = agent.generators()
    before = generator.get_state()
    collector = _collector(env, agent.policy, 64 * 20, same_td)
    generator.set_state(before)
    if slot_major:
        assert time_major_buffer(collector)
    frames = 0
    for batch in collector:
        agent.set_progress(frames)
        agent.update(batch)
        frames += batch.numel()
        if frames >= batches * 64 * 20:
            break
    collector.shutdown()
    return agent.tables()


@pytest.mark.parametrize("name", ["central_q", "decentral_q", "linear_sarsa"])
@pytest.mark.parametrize("same_td", [False, True])
def test_a_learner_trained_through_the_lean_path_learns_the_identical_table(name, same_td):
    full = _train(name, "full", 4)
    lean = _train(name, "lean", 4, same_td)
    assert full.keys() == lean.keys()
    for key in full:
        assert torch.equal(_bits(full[key]), _bits(lean[key])), (name, key)
    assert any(bool((v != 0).any()) for v in full.values())  # the updates did something


@pytest.mark.parametrize("name", ["central_q", "decentral_q", "linear_sarsa"])
def test_a_learner_trained_on_the_slot_major_buffer_learns_the_identical_table(name):
    # The trainer's collector keeps its [B, T] batch in [T, B] memory (time_major_buffer):
    # the learners read the same values through other strides.
    full = _train(name, "lean", 4, same_td=True)
    slot_major = _train(name, "lean", 4, same_td=True, slot_major=True)
    for key in full:
        assert torch.equal(_bits(full[key]), _bits(slot_major[key])), (name, key)


@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
def test_the_slot_major_buffer_holds_the_default_batches(preset):
    b, t = 16, 50
    envs = [UavNomaEnv(preset, batch_size=b, seed=5, keys="lean") for _ in range(2)]
    default = iter(_collector(envs[0], MaskedRandomPolicy(3), b * t, same_td=True))
    collector = _collector(envs[1], MaskedRandomPolicy(3), b * t, same_td=True)
    assert time_major_buffer(collector)
    slot_major = iter(collector)
    for i in range(4):  # across episode ends (50-slot batches of 40-slot episodes)
        d, s = next(default), next(slot_major)
        assert s.batch_size == d.batch_size == (b, t) and s.names == d.names
        assert set(_leaves(s)) == set(_leaves(d))
        assert_same_bits(s, d, f"{preset} batch {i}")
        for key, value in _leaves(s).items():
            assert value.transpose(0, 1).is_contiguous(), key  # each slot one block


@pytest.mark.parametrize("own_keys", [False, True])
@pytest.mark.parametrize("name", sorted(AGENTS))
def test_every_learner_finds_its_keys_in_a_lean_batch(name, own_keys):
    # In the lean set, and in the trainer's env for it (the keys it declares it reads).
    cfg = load_config("paper_2uav", [f"agent={name}"])
    keys = training_keys(cfg) if own_keys else "lean"
    env = UavNomaEnv(cfg.scenario, batch_size=8, seed=0, keys=keys)
    agent = make_agent(cfg, env.sim, seed=0)
    collector = _collector(env, agent.policy, 8 * 4)
    batch = next(iter(collector))
    collector.shutdown()
    agent.set_progress(0)
    agent.update(batch)  # a missing key raises KeyError


@pytest.mark.parametrize("preset", ["tiny_1uav", "paper_2uav", "n4_uav"])
@pytest.mark.parametrize("keys", ["lean", ["users", ("agents", "info", "position")], []])
def test_key_sets_have_matching_specs(preset, keys):
    env = UavNomaEnv(preset, batch_size=3, seed=1, keys=keys)
    check_env_specs(env)
    assert ("agents", "action_mask") in env.key_set
    obs = {(k,) if isinstance(k, str) else k for k in env.observation_spec.keys(True, True)}
    assert obs == set(env.key_set)


def test_key_choices_are_resolved_and_checked():
    assert resolve_keys("full") == FULL_KEYS
    assert resolve_keys("lean") == LEAN_KEYS
    # Any order, strings or tuples; the mask always comes along; FULL_KEYS order out.
    assert resolve_keys(["users", ("state",)]) == (
        ("agents", "action_mask"),
        ("state",),
        ("users",),
    )
    with pytest.raises(ValueError, match="no observation key"):
        resolve_keys(["user"])
    with pytest.raises(ValueError, match="'full', 'lean'"):
        resolve_keys("minimal")


def test_lean_env_with_extra_keys_on_request():
    env = UavNomaEnv("paper_2uav", batch_size=4, seed=0, keys=[*LEAN_KEYS, "users", "assoc"])
    full = UavNomaEnv("paper_2uav", batch_size=4, seed=0)
    td = env.rollout(45, MaskedRandomPolicy(0), break_when_any_done=False)
    ref = full.rollout(45, MaskedRandomPolicy(0), break_when_any_done=False)
    assert ("next", "users") in td.keys(True) and ("next", "slot") not in td.keys(True)
    assert_same_bits(td, ref, "rollout")


def _structure(td: TensorDictBase) -> dict[tuple[str, ...], tuple]:
    """Every leaf's key, dtype and shape, and every sub-tensordict's batch size."""
    out = {}
    for key, value in td.items(True):
        key = (key,) if isinstance(key, str) else key
        out[key] = value.batch_size if isinstance(value, TensorDictBase) else value.dtype
    return out


@pytest.mark.parametrize(
    ("name", "keys"),
    [("central_q", "lean"), ("decentral_q", "full"), ("dqn", "lean"), ("qmix", "lean")],
)
def test_the_lean_step_returns_what_torchrl_generic_step_returns(name, keys):
    # UavNomaEnv.step_and_maybe_reset skips TorchRL's generic bookkeeping on slots that end
    # no episode: both outputs must be the generic path's, structure and bits, over episode
    # ends (which take the generic path) and with each learner's policy writing its keys.
    cfg = load_config("paper_2uav", [f"agent={name}", "scenario.episode_length=7"])
    pair = [UavNomaEnv(cfg.scenario, batch_size=6, seed=4, keys=keys) for _ in range(2)]
    agents = [make_agent(cfg, env.sim, 2) for env in pair]
    tds = [agent.policy(env.reset()) for agent, env in zip(agents, pair, strict=True)]
    generic = type(pair[0]).__mro__[1].step_and_maybe_reset  # EnvBase's
    for t in range(20):
        assert pair[0]._lean_step_applies(tds[0])  # the lean path is the one under test
        lean_step, lean_next = pair[0].step_and_maybe_reset(tds[0])
        ref_step, ref_next = generic(pair[1], tds[1])
        for a, b, what in ((lean_step, ref_step, "step"), (lean_next, ref_next, "next root")):
            assert _structure(a) == _structure(b), (t, what)
            assert_same_bits(a, b, f"{what} {t}")
        tds = [agent.policy(td) for agent, td in zip(agents, (lean_next, ref_next), strict=True)]


def test_the_lean_step_leaves_unusual_inputs_to_torchrl():
    env = UavNomaEnv("paper_2uav", batch_size=3, seed=0, keys="lean")
    td = MaskedRandomPolicy(0)(env.reset())
    assert env._lean_step_applies(td)
    td.set("_step", torch.ones(3, dtype=torch.bool))
    assert not env._lean_step_applies(td)
    td.del_("_step")
    env.step(td)  # now carries "next": a second step must see it (TorchRL's rule)
    assert not env._lean_step_applies(td)


def test_a_learner_reading_a_key_the_env_lacks_is_refused_when_defined():
    from deepnoma.agents import CentralQ

    with pytest.raises(TypeError, match=r"reads names \('joint',\), which the env does not"):
        type("Bad", (CentralQ,), {"reads": (("joint",),)})


def test_the_tabular_trainers_env_emits_only_what_they_read():
    cfg = load_config("paper_2uav", ["agent=central_q"])
    env = UavNomaEnv(cfg.scenario, batch_size=2, seed=0, keys=training_keys(cfg))
    assert set(env.key_set) == {("joint_index",), ("agents", "action_mask"), *LOGGED}
    assert training_keys(load_config("paper_2uav", ["agent=vdn"])) == "lean"


def test_the_lean_step_carries_what_a_policy_writes_as_torchrl_does():
    # A policy may write more than the action (a non-tensor note, an extra tensor): the next
    # root keeps them, as TorchRL's step_mdp does.
    pair = [UavNomaEnv("paper_2uav", batch_size=3, seed=1, keys="lean") for _ in range(2)]
    generic = type(pair[0]).__mro__[1].step_and_maybe_reset
    outs = []
    for env, step in zip(pair, (type(pair[0]).step_and_maybe_reset, generic), strict=True):
        td = MaskedRandomPolicy(0)(env.reset())
        td.set(("agents", "logits"), torch.ones(3, 2, 4))
        td.set("note", NonTensorData("explore", batch_size=[3]))
        outs.append(step(env, td)[1])
    assert _structure(outs[0]) == _structure(outs[1])
    assert outs[0]["note"] == outs[1]["note"] == "explore"
    assert torch.equal(outs[0]["agents", "logits"], outs[1]["agents", "logits"])
