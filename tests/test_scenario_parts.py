"""The scenario's parts: user models, channel models, their registries, the demand map.

The paper's defaults (static users, free space) must stay bit-identical to the code before the
parts existed: the fingerprints below were recorded from that code (same draws, rewards and
cells, in both seeding layouts, and the same common user draws).
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepnoma import physics
from deepnoma.config import ConfigError, ScenarioConfig, load_config
from deepnoma.envs import UavNomaEnv, draw_user_sequence
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles import (
    BOUND_LABEL,
    even_split_bound,
    optimization_placement,
    oracle_static,
    oracle_vi,
    per_slot_bound,
)
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.scenario import MovingUsers, Registry, UserModel


def _h(t: torch.Tensor) -> str:
    return hashlib.sha256(t.detach().cpu().contiguous().numpy().tobytes()).hexdigest()[:16]


def _scenario(preset: str = "paper_2uav", *overrides: str):
    return load_config(preset, list(overrides)).scenario


# Recorded with the code before user and channel models were parts (same torch version).
_BEFORE = {
    "paper_2uav/shared": ("c7cde8271d76060b", "fcb24de77c3e3888", "3217ec341df91e47"),
    "paper_2uav/per_copy": ("ff5254ad0dcd4577", "750cc61740e26938", "3654d8ecae7abf85"),
    "n4_uav/shared": ("52facc9832cb723f", "331e1afbafad75ca", "a7c49d8172146839"),
    "n4_uav/per_copy": ("5f3f2bb15ae3c0e8", "bba6b432f0c06cc2", "034d0040c0f0398f"),
    "paper_2uav/seq": "6da659a2d82e3f8a",
    "paper_2uav/seq1": "a3e435e10ae69bc2",
    "n4_uav/seq": "8202faa41329f64f",
    "env/reward": "97bffd2d73ce3ef6",
    "env/users": "a20f88fd94fb5037",
}


def _fingerprint(sim: NomaSimulator, steps: int = 90) -> tuple[str, str, str]:
    g = torch.Generator().manual_seed(1)
    users, rew, idx = [], [], []
    for _ in range(steps):
        a = torch.randint(sim.n_actions, (sim.batch_size, sim.n_uavs), generator=g)
        o = sim.step(a)
        users.append(o.users)
        rew.append(o.rewards.central)
        idx.append(sim.index)
        if o.truncated.any():
            sim.reset(o.truncated)
    return _h(torch.stack(users)), _h(torch.stack(rew)), _h(torch.stack(idx))


@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
@pytest.mark.parametrize("seeding", ["shared", "per_copy"])
def test_the_paper_defaults_draw_and_reward_as_before(preset, seeding):
    sc = _scenario(preset)
    assert sc.users.model == "static" and sc.channel.model == "free_space"
    sim = NomaSimulator(sc, batch_size=8, seed=3, seeding=seeding)
    assert not sim.general_gains  # the integer-key / LUT fast path
    assert _fingerprint(sim) == _BEFORE[f"{preset}/{seeding}"]


def test_the_common_draws_and_the_env_are_as_before():
    sc = _scenario()
    assert _h(draw_user_sequence(sc, 40, batch_size=16, seed=12345)) == _BEFORE["paper_2uav/seq"]
    assert _h(draw_user_sequence(sc, 40, seed=7)) == _BEFORE["paper_2uav/seq1"]
    n4 = _scenario("n4_uav")
    assert _h(draw_user_sequence(n4, 40, batch_size=16, seed=12345)) == _BEFORE["n4_uav/seq"]
    env = UavNomaEnv("paper_2uav", batch_size=4, seed=0)
    td = env.rollout(50, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    assert _h(td["next", "reward"]) == _BEFORE["env/reward"]
    assert _h(td["next", "users"]) == _BEFORE["env/users"]


def test_the_yaml_users_without_model_mean_the_static_model():
    explicit = _scenario("paper_2uav", "scenario.users.model=static")
    assert explicit == _scenario("paper_2uav")
    assert type(explicit.users) is UserModel


# ----------------------------------------------------------------------------- physics
def test_the_general_gain_path_equals_the_key_path_on_free_space_gains():
    sc = _scenario()
    sim = NomaSimulator(sc, batch_size=1)
    g = torch.Generator().manual_seed(0)
    index = torch.randint(sim.n_cells, (64, 3), generator=g)  # 3 UAVs, collisions included
    present = torch.rand(64, sim.user_cells.shape[0], generator=g) < 0.6
    d2 = physics.squared_cell_distance(sim.cells[index], sim.user_cells)
    keys = physics.association_keys(d2)
    lut = physics.gain_lut((sim.nx - 1) ** 2 + (sim.ny - 1) ** 2, sim.params)
    fast = physics.evaluate(keys, present, index, lut, sim.params)
    general = physics.evaluate_gains(lut[d2 + 1], present, index, sim.params)
    for name in ("central", "per_uav", "rate", "assoc", "shared"):
        assert torch.equal(getattr(fast, name), getattr(general, name)), name
    # Fixed association through the mean-gain keys gives the same too.
    fixed = physics.evaluate_gains(
        lut[d2 + 1], present, index, sim.params, serving=physics.serving_uav(keys)
    )
    assert torch.equal(fixed.rate, fast.rate)


def test_the_general_association_picks_the_highest_gain_ties_to_the_lowest_index():
    gains = torch.tensor([[[1.0, 5.0, 2.0, 3.0], [4.0, 5.0, 1.0, 3.0], [0.5, 1.0, 9.0, 3.0]]])
    present = torch.tensor([[True, True, True, False]])
    out = physics.evaluate_gains(gains, present, torch.tensor([[0, 1, 2]]), physics.ChannelParams())
    assert out.assoc.tolist() == [[1, 0, 2, -1]]  # column 1 ties between UAVs 0 and 1
    snr = physics.ChannelParams().snr_scale
    expected = [math.log2(1 + snr * 5.0), math.log2(1 + snr * 4.0), math.log2(1 + snr * 9.0)]
    assert out.rate[0].tolist() == pytest.approx(expected, rel=1e-6)


def test_the_los_mean_gain_is_the_formula_at_hand_computed_points():
    sc = _scenario("paper_2uav_los")
    ch = sc.channel
    assert ch.model == "los" and ch.los_parameters == (9.61, 0.16, 1.0, 20.0)
    h = ch.altitude_m
    for d2_cells, theta in ((0, 90.0), (100, 45.0)):  # directly below; 100 m away at 100 m
        p = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (theta - 9.61)))
        d2_m = d2_cells * ch.cell_size_m**2 + h**2
        expected = (p * 10 ** (-0.1) + (1 - p) * 10 ** (-2.0)) / d2_m
        got = ch.mean_gain(torch.tensor([d2_cells]), torch.float64)
        assert float(got) == pytest.approx(expected, rel=1e-12)
    assert float(ch.mean_gain(torch.tensor([0]), torch.float64)) < 1 / h**2  # an excess loss


@pytest.mark.parametrize("env", ["suburban", "urban", "dense_urban", "highrise_urban"])
@pytest.mark.parametrize("cell", [10.0, 100.0])
def test_the_los_mean_gain_falls_with_distance_so_the_key_path_applies(env, cell):
    sc = _scenario(
        "paper_2uav_los",
        f"scenario.channel.environment={env}",
        f"scenario.channel.cell_size_m={cell}",
    )
    assert physics.gain_falls_with_distance(sc.channel, 63**2 + 31**2)
    assert not NomaSimulator(sc, batch_size=1).general_gains


def test_a_mean_gain_that_does_not_fall_takes_the_general_path():
    class Bumpy(physics.ChannelParams):  # gains rise from 2 cells away: nearest is not best
        def mean_gain(self, d2_cells, dtype=torch.float32):
            base = physics.gain_of_distance(d2_cells, self, torch.float64)
            return (base * (1 + 10.0 * (d2_cells >= 4))).to(dtype)

    params = Bumpy()
    assert not physics.gain_falls_with_distance(params, 100)
    sc = _scenario("tiny_2uav").model_copy(update={"channel": params})
    sim = NomaSimulator(sc, batch_size=2, seed=0)
    assert sim.general_gains
    out = sim.step(torch.zeros(2, 2, dtype=torch.long))
    gains = sim.gains_at(sim.index)
    expected = torch.where(out.users, gains.argmax(-2), -1)
    assert torch.equal(out.rewards.assoc.long(), expected)


@pytest.mark.parametrize("kind,k", [("rayleigh", 0.0), ("rician", 3.0), ("rician", 0.0)])
def test_fading_powers_have_unit_mean_and_the_right_spread(kind, k):
    g = torch.Generator().manual_seed(0)
    words = torch.randint(-(2**63), 2**63 - 1, (200_000, 2), generator=g)
    power = physics.fading_power(words, kind, k, torch.float64)
    assert float(power.mean()) == pytest.approx(1.0, abs=0.01)
    # E|h|^4 = (2 + 4K + K^2) / (1 + K)^2 for Rician (2 for Rayleigh).
    assert float(power.square().mean()) == pytest.approx(
        (2 + 4 * k + k * k) / (1 + k) ** 2, rel=0.03
    )
    assert float(power.max()) < physics.FADING_PEAK


def test_faded_gains_average_to_the_mean_gain_in_the_simulator():
    sc = _scenario("tiny_2uav", "scenario.channel.fading=rayleigh")
    sim = NomaSimulator(sc, batch_size=4096, seed=0)
    assert sim.general_gains and sim.extra_words == 2 * 2  # one word per (UAV, user)
    mean = sim.gains_at(sim.index)
    ratios = []
    for _ in range(4):  # the slots' own fading draws: 4 x 4096 x 2 UAVs x 2 users
        _, words = sim._draw_slot(None)
        ratios.append(sim.gains_at(sim.index, words) / mean)
    ratio = torch.stack(ratios)
    assert float(ratio.mean()) == pytest.approx(1.0, abs=0.02)
    assert float(ratio.var()) == pytest.approx(1.0, abs=0.1)  # exponential: variance 1


# ----------------------------------------------------------------------------- user models
@settings(max_examples=25, deadline=None)
@given(
    nx=st.integers(3, 12),
    ny=st.integers(3, 12),
    w=st.integers(1, 3),
    h=st.integers(1, 3),
    speed=st.integers(1, 4),
    move_every=st.integers(1, 3),
    drift=st.booleans(),
    vx=st.integers(-5, 5),
    seed=st.integers(0, 2**31),
)
def test_moving_clusters_stay_on_the_grid(nx, ny, w, h, speed, move_every, drift, vx, seed):
    users: dict = {"model": "moving", "clusters": [{"x": [1, w], "y": [1, h], "p": 1.0}]}
    users["move_every"] = move_every
    if drift:
        users |= {"motion": "drift", "velocity": [[vx, 1]]}
    else:
        users["speed"] = speed
    sc = ScenarioConfig.model_validate(
        {"name": "m", "grid": {"nx": nx, "ny": ny}, "users": users, "episode_length": 30}
    )
    sim = NomaSimulator(sc, batch_size=3, seed=seed % 1000)
    part = sim.users_part
    for _ in range(30):
        out = sim.step(torch.zeros(3, 2, dtype=torch.long))
        off = part.offset
        assert (off >= 0).all() and (off <= part.limit).all()
        # p = 1: users exactly fill the rectangle where it was when they were drawn.
        assert int(out.users.sum()) == 3 * w * h


def test_moving_clusters_move_and_overlaps_combine_independent_users():
    sc = _scenario("paper_2uav", "scenario.users.model=moving")
    sim = NomaSimulator(sc, batch_size=4, seed=0)
    assert sim.user_cells.shape[0] == sim.n_cells  # any cell may hold a user
    start = sim.users_part.offset.clone()
    for _ in range(10):
        sim.step(torch.zeros(4, 2, dtype=torch.long))
    assert not torch.equal(sim.users_part.offset, start)  # random waypoints: they moved
    # Two drifting 2x1 clusters meet: cell (3, 1) is covered by both after one move.
    drift = _scenario(
        "tiny_2uav",
        "scenario.users={model: moving, motion: drift, velocity: [[1, 0], [-1, 0]], clusters: "
        "[{x: [1, 2], y: [1, 1], p: 0.5}, {x: [4, 5], y: [1, 1], p: 0.2}]}",
    )
    sim = NomaSimulator(drift, batch_size=1, seed=0)
    prob = sim.presence_probability()[0].view(5, 5)[:, 0].tolist()
    assert prob == [0.5, 0.5, 0.0, 0.2, 0.2]
    sim.step(torch.zeros(1, 2, dtype=torch.long))
    prob = sim.presence_probability()[0].view(5, 5)[:, 0].tolist()
    assert prob == pytest.approx([0.0, 0.5, 1 - 0.5 * 0.8, 0.2, 0.0], abs=1e-15)


def test_time_varying_presence_follows_the_profile():
    profile = [0.2, 1.0, 0.0, 0.5]
    sc = _scenario(
        "tiny_2uav",
        "scenario.users.model=time_varying",
        f"scenario.users.profile={profile}",
        "scenario.users.clusters=[{x: [1, 5], y: [1, 5], p: 0.8}]",
    )
    draws = draw_user_sequence(sc, 8, batch_size=400, seed=0).double()  # [T, R, 25]
    freq = draws.mean((1, 2))
    expected = torch.tensor([0.8 * profile[t % 4] for t in range(8)], dtype=torch.float64)
    assert torch.allclose(freq, expected, atol=0.01)
    sim = NomaSimulator(sc, batch_size=400, seed=1, seeding="per_copy")
    freq_sim = torch.stack(
        [sim.step(torch.zeros(400, 2, dtype=torch.long)).users for _ in range(8)]
    )
    assert torch.allclose(freq_sim.double().mean((1, 2)), expected, atol=0.01)


def test_cluster_profiles_move_demand_between_clusters():
    """Each cluster follows its own profile (times the common one), slot by slot."""
    west, east = [1.0, 0.0, 0.5], [0.0, 1.0, 0.5]
    sc = _scenario(
        "tiny_2uav",
        "scenario.users.model=time_varying",
        "scenario.users.profile=[1.0, 0.5]",
        f"scenario.users.cluster_profiles=[{west}, {east}]",
        "scenario.users.clusters=[{x: [1, 2], y: [1, 5], p: 0.8}, {x: [4, 5], y: [1, 5], p: 0.6}]",
    )
    draws = draw_user_sequence(sc, 12, batch_size=400, seed=0).double()  # [T, R, C]
    cells = sc.users.probability_map(5, 5).reshape(-1) > 0
    x_of = torch.arange(25)[cells] // 5  # 0-based x of each candidate cell
    for t in range(12):
        common = [1.0, 0.5][t % 2]
        for xs, p, prof in (((0, 1), 0.8, west), ((3, 4), 0.6, east)):
            inside = (x_of == xs[0]) | (x_of == xs[1])
            expected = p * common * prof[t % 3]
            assert draws[t][:, inside].mean().item() == pytest.approx(expected, abs=0.03)
    assert sc.users.slot_factors(5, 5).shape == (6, 5, 5)  # lcm(2, 3) slots
    with pytest.raises(ConfigError, match="cluster_profiles gives 1 profiles for 2 clusters"):
        _scenario(
            "paper_2uav",
            "scenario.users.model=time_varying",
            "scenario.users.profile=[1.0]",
            "scenario.users.cluster_profiles=[[1.0, 0.0]]",
        )
    with pytest.raises(ConfigError, match=r"cluster_profiles have lengths \[1, 2\]"):
        _scenario(
            "paper_2uav",
            "scenario.users.model=time_varying",
            "scenario.users.profile=[1.0]",
            "scenario.users.cluster_profiles=[[1.0], [0.0, 1.0]]",
        )


_DYNAMIC = [
    ("scenario.users.model=moving", "scenario.channel.fading=rayleigh"),
    ("scenario.users.model=moving", "scenario.users.motion=drift"),
    ("scenario.users.model=time_varying", "scenario.users.profile=[0.3,1.0]"),
    ("scenario.channel.fading=rician", "scenario.channel.rician_k=2.0"),
]


@pytest.mark.parametrize("overrides", _DYNAMIC)
@pytest.mark.parametrize("seeding", ["shared", "per_copy"])
def test_a_restored_simulator_continues_bit_identically(overrides, seeding):
    sc = _scenario("paper_2uav", *overrides)
    sim = NomaSimulator(sc, batch_size=4, seed=2, seeding=seeding)
    g = torch.Generator().manual_seed(0)
    actions = torch.randint(4, (70, 4, 2), generator=g)
    for a in actions[:25]:
        sim.step(a)
    state = sim.get_state()
    later = [sim.step(a) for a in actions[25:]]
    other = NomaSimulator(sc, batch_size=4, seed=99, seeding=seeding)
    other.set_state(state)
    again = [other.step(a) for a in actions[25:]]
    for x, y in zip(later, again, strict=True):
        assert torch.equal(x.users, y.users)
        assert torch.equal(x.rewards.central, y.rewards.central)


@pytest.mark.parametrize("fading", ["none", "rayleigh"])
def test_per_copy_moving_users_and_fading_do_not_depend_on_the_batch(fading):
    sc = _scenario(
        "paper_2uav",
        "scenario.users.model=moving",
        f"scenario.channel.fading={fading}",
        "scenario.start=[[1,1],[2,2]]",
    )
    big = NomaSimulator(sc, batch_size=3, seed=4, seeding="per_copy")
    one = NomaSimulator(sc, batch_size=1, seed=int(big.copy_seeds[2]), seeding="per_copy")
    for _ in range(12):
        a = big.step(torch.zeros(3, 2, dtype=torch.long))
        b = one.step(torch.zeros(1, 2, dtype=torch.long))
        assert torch.equal(a.users[2], b.users[0])
        assert torch.equal(a.rewards.rate[2], b.rewards.rate[0])
    assert torch.equal(big.users_part.offset[2], one.users_part.offset[0])


@pytest.mark.parametrize("model", ["moving", "time_varying"])
def test_common_draws_replay_for_dynamic_users(model):
    extra = ["scenario.users.profile=[0.5,1.0]"] if model == "time_varying" else []
    sc = _scenario("paper_2uav", f"scenario.users.model={model}", *extra)
    draws = draw_user_sequence(sc, 40, batch_size=5, seed=3)
    assert torch.equal(draws, draw_user_sequence(sc, 40, batch_size=5, seed=3))
    for policy_seed in (0, 1):  # two policies meet the same users
        env = UavNomaEnv(sc, batch_size=5, start_cells=sc.test_start)
        env.replay_users(draws)
        td = env.rollout(40, MaskedRandomPolicy(seed=policy_seed), break_when_any_done=False)
        assert torch.equal(td["next", "users"].transpose(0, 1), draws)


# ----------------------------------------------------------------------------- the demand map
@pytest.mark.parametrize("kind", ["presence", "probability"])
def test_the_demand_map_is_published_on_request(kind):
    sc = _scenario(
        "paper_2uav", "scenario.users.model=moving", f"scenario.observation.demand={kind}"
    )
    env = UavNomaEnv(sc, batch_size=3, seed=0, keys="lean")
    assert ("demand",) in env.key_set
    td = env.rollout(5, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    demand = td["next", "demand"]
    assert demand.shape == (3, 5, 20, 10) and demand.dtype == torch.float32
    if kind == "presence":
        flat = td["next", "demand"].reshape(3, 5, -1)[..., env.sim.user_index]
        full = UavNomaEnv(sc, batch_size=3, seed=0).rollout(
            5, MaskedRandomPolicy(seed=0), break_when_any_done=False
        )
        assert torch.equal(flat, full["next", "users"].float())
    else:
        prob = env.sim.presence_probability().float()
        assert torch.equal(demand[:, -1].reshape(3, -1)[:, env.sim.user_index], prob)
    assert ("demand",) not in UavNomaEnv("paper_2uav", batch_size=1).key_set


def test_the_gym_and_pettingzoo_faces_put_the_demand_map_in_info():
    from deepnoma.envs import UavNomaGymEnv, UavNomaParallelEnv

    sc = _scenario("paper_2uav", "scenario.observation.demand=presence")
    gym_env = UavNomaGymEnv(sc)
    _, info = gym_env.reset(seed=0)
    assert info["demand"].shape == (20, 10) and not info["demand"].any()
    _, _, _, _, info = gym_env.step(np.zeros(2, dtype=np.int64))
    assert info["demand"].sum() == info["users"].sum()
    pz = UavNomaParallelEnv(sc)
    _, infos = pz.reset(seed=0)
    assert all(i["demand"].shape == (20, 10) for i in infos.values())


# ----------------------------------------------------------------------------- oracles
def test_the_oracles_refuse_what_they_cannot_solve_exactly():
    moving = _scenario("tiny_2uav", "scenario.users.model=moving")
    with pytest.raises(ConfigError, match=r"oracle_static.*users\.model='moving'"):
        oracle_static(moving, n_draws=8)
    faded = _scenario("tiny_2uav", "scenario.channel.fading=rayleigh")
    with pytest.raises(ConfigError, match=r"oracle_vi.*fading='rayleigh'"):
        oracle_vi(faded, n_draws=8)
    varying = _scenario(
        "paper_2uav", "scenario.users.model=time_varying", "scenario.users.profile=[1]"
    )
    with pytest.raises(ConfigError, match=r"optimization baseline.*time_varying"):
        optimization_placement(varying)


def test_the_oracles_stay_exact_under_the_los_channel():
    sc = _scenario("tiny_2uav", "scenario.channel.model=los")
    best = oracle_static(sc, n_draws=16)
    assert best.exact and best.label == "optimal"
    assert sorted(map(tuple, best.cells.tolist())) == [(2, 2), (4, 4)]


def test_the_per_slot_bound_is_labelled_and_bounds_a_policy():
    sc = _scenario("tiny_2uav", "scenario.users.model=moving", "scenario.episode_length=10")
    draws = draw_user_sequence(sc, 10, batch_size=16, seed=0)
    bound = per_slot_bound(sc, draws)
    assert bound.label == BOUND_LABEL and "upper bound" in bound.label
    env = UavNomaEnv(sc, batch_size=16, start_cells=sc.test_start)
    env.replay_users(draws)
    td = env.rollout(10, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    reward = td["next", "reward"][..., 0].double()  # [R, T]
    assert (reward <= bound.per_draw * (1 + 1e-6)).all()  # the env computes in float32
    assert (bound.per_draw.mean(0) >= bound.per_slot - 1e-9).all()
    with pytest.raises(ConfigError, match="max_elements"):
        per_slot_bound(sc, draws, max_elements=700 * 2 * 25)
    with pytest.raises(ConfigError, match="even_split_bound"):
        per_slot_bound(sc, draws, max_elements=10)
    # The loose bound holds where the search is too large, and is looser than the search.
    loose = even_split_bound(sc, draws)
    assert (loose >= bound.per_draw * (1 - 1e-12)).all()  # tight here: one-cell clusters
    block = _scenario("tiny_2uav", "scenario.users.clusters=[{x: [1, 2], y: [1, 2], p: 0.9}]")
    block_draws = draw_user_sequence(block, 3, batch_size=8, seed=0)
    loose, exact = even_split_bound(block, block_draws), per_slot_bound(block, block_draws)
    assert (loose >= exact.per_draw).all() and (loose > exact.per_draw).any()


# ----------------------------------------------------------------------------- bad configs
@pytest.mark.parametrize(
    "overrides,fragment",
    [
        (
            ["scenario.users.model=moveing"],
            "model='moveing' is not a registered scenario.users model; did you mean 'moving'? "
            "registered: static, moving, time_varying",
        ),
        (["scenario.channel.model=lost"], "registered: free_space, los"),
        (
            ["scenario.users.model=time_varying", "scenario.users.profile=[]"],
            "scenario.users.profile = []",
        ),
        (
            ["scenario.users.model=time_varying", "scenario.users.profile=[0.5,1.5]"],
            "scenario.users.profile.1 = 1.5",
        ),
        (
            ["scenario.users.model=time_varying", "scenario.users.profile=[0,0]"],
            "profile is zero in every slot",
        ),
        (["scenario.users.model=time_varying"], "scenario.users.profile"),
        (
            ["scenario.channel.fading=rician", "scenario.channel.rician_k=-1"],
            "scenario.channel.rician_k = -1",
        ),
        (["scenario.channel.fading=rician"], "fading=rician needs its K factor"),
        (["scenario.channel.rician_k=2"], "rician_k=2 is the K factor of Rician fading"),
        (["scenario.channel.environment=urban"], "scenario.channel.environment: unknown key"),
        (
            ["scenario.users.model=moving", "scenario.users.velocity=[[1,0]]"],
            "velocity applies to motion=drift only",
        ),
        (["scenario.observation.demand=maps"], "scenario.observation.demand = 'maps'"),
    ],
)
def test_bad_scenario_parts_exit_with_a_clear_message(overrides, fragment):
    with pytest.raises(ConfigError) as err:
        load_config("paper_2uav", overrides)
    assert fragment in str(err.value)


def test_the_registries_refuse_unusable_classes():
    reg = Registry("scenario.users", "static")
    reg.base = UserModel

    class Plain(UserModel):
        pass

    with pytest.raises(TypeError, match="taken"):
        reg.register(UserModel)
        reg.register(Plain)  # inherits model='static': the name is taken
    with pytest.raises(TypeError, match="must subclass UserModel"):
        reg.register(physics.ChannelParams)
    assert issubclass(MovingUsers, UserModel)


def test_the_report_puts_a_labelled_bound_in_place_of_the_oracles_for_moving_users(tmp_path):
    from deepnoma.evaluation.report import _markdown, evaluate_runs, summary_rows, write_report
    from deepnoma.training.trainer import Trainer

    overrides = [
        "scenario.users.model=moving",
        "agent=central_q",
        "train.total_frames=2000",
        "train.envs=10",
        "train.steps_per_batch=20",
        "train.progress=false",
        "train.eval_every=0",
        "logger=csv",
        "eval.draws=8",
        "eval.slots=20",
        "eval.steady_slots=5",
    ]
    Trainer(load_config("tiny_2uav", overrides), tmp_path / "run").run()
    report = evaluate_runs([tmp_path / "run"])
    assert set(report.methods) == {"per_slot_bound", "central_q"}  # no oracle claims exactness
    bound = report.methods["per_slot_bound"]
    assert bound.kind == "bound" and BOUND_LABEL in bound.note
    rows = {r["method"]: r for r in summary_rows(report)}
    assert rows["central_q"]["gap_per_slot_bound"] >= 0  # the bound is above the learner
    assert "| per_slot_bound (upper bound) |" in _markdown(list(rows.values()), report)
    # Without the paper's learner and baseline there is no Figure 3; the rest is written.
    Trainer(load_config("tiny_2uav", [*overrides, "agent=decentral_q"]), tmp_path / "d").run()
    written = write_report(evaluate_runs([tmp_path / "d"]), tmp_path / "report", False)
    assert "fig3_sum_rate_central_vs_optimization" not in written
    assert "fig6_sum_rate_all_methods" in written and (tmp_path / "report" / "table.md").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper_2uav_los", "n4_uav_moving", "paper_2uav_daily"])
def test_the_new_presets_train_and_evaluate_end_to_end(preset, tmp_path):
    from deepnoma.evaluation.report import evaluate_runs, summary_rows
    from deepnoma.training.trainer import Trainer

    short = ["train.total_frames=20480", "train.progress=false", "train.eval_every=0"]
    cfg = load_config(preset, [*short, "logger=csv", "eval.draws=16"])
    Trainer(cfg, tmp_path / "run").run()
    report = evaluate_runs([tmp_path / "run"])
    rows = {r["method"]: r for r in summary_rows(report)}
    if preset == "paper_2uav_los":  # a deterministic mean channel: the oracles are exact
        assert {"optimization", "oracle_static", "oracle_vi"} <= set(rows)
    else:  # too large for the exhaustive bound: the loose one is the reference
        assert set(report.reference) == {"even_split_bound"}
        assert rows[cfg.agent]["gap_even_split_bound"] > 0


def test_replayed_probabilities_are_those_the_replayed_users_were_drawn_with():
    sc = _scenario(
        "paper_2uav", "scenario.users.model=moving", "scenario.observation.demand=probability"
    )
    draws, prob = draw_user_sequence(sc, 40, batch_size=4, seed=1, with_probability=True)
    assert torch.equal(draws, draw_user_sequence(sc, 40, batch_size=4, seed=1))
    assert prob.shape == (41, 4, 200)
    assert not draws[prob[:-1] == 0].any()  # users only where their slot's probability is > 0
    env = UavNomaEnv(sc, batch_size=4, start_cells=sc.test_start)
    env.replay_users(draws, prob)
    td = env.rollout(40, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    shown = td["next", "demand"].reshape(4, 40, -1)[..., env.sim.user_index]
    assert torch.equal(shown, prob[1:].transpose(0, 1).float())  # the coming slot's map
    with pytest.raises(ValueError, match="one slot more than the draws"):
        env.replay_users(draws, prob[:-1])
    static = _scenario("paper_2uav")
    d, p = draw_user_sequence(static, 3, seed=0, with_probability=True)
    assert torch.equal(d, draw_user_sequence(static, 3, seed=0)) and p.shape == (4, 30)
    # One realization's probabilities: the same draws, the first rows of the full ones.
    for scenario in (sc, static):
        full = draw_user_sequence(scenario, 40, batch_size=4, seed=1, with_probability=True)
        first = draw_user_sequence(
            scenario, 40, batch_size=4, seed=1, with_probability=True, probability_rows=1
        )
        assert torch.equal(first[0], full[0]) and torch.equal(first[1], full[1][:, :1])
