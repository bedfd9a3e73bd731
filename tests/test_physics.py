import math

import pytest
import torch
from hypothesis import assume, given
from hypothesis import strategies as st

from deepnoma import physics
from deepnoma.config.loader import channel_params_from_preset
from deepnoma.physics import ChannelParams

PAPER = ChannelParams()
SNR = 10 ** (2.3) * 1e-3 / 1e-11  # 23 dBm over -80 dBm, in watts


def users_at(nx, ny, *cells):
    u = torch.zeros(nx, ny, dtype=torch.bool)
    for x, y in cells:
        u[x - 1, y - 1] = True
    return u


def test_snr_scale_is_p_over_sigma2():
    assert PAPER.snr_scale == pytest.approx(1.9952623e10, rel=1e-7)
    assert PAPER.snr_scale == pytest.approx(SNR, rel=1e-12)


def test_one_uav_straight_above_one_user():
    out = physics.rewards(torch.tensor([[3, 4]]), users_at(5, 5, (3, 4)), PAPER, torch.float64)
    expected = math.log2(1 + 1.995262315e10 / 100**2)
    assert out.central.item() == pytest.approx(expected, rel=1e-9)
    assert out.rate.tolist() == pytest.approx([expected], rel=1e-9)
    assert out.per_uav.tolist() == pytest.approx([expected], rel=1e-9)
    assert out.assoc[2, 3].item() == 0
    assert (out.assoc.flatten()[torch.arange(25) != 2 * 5 + 3] == -1).all()


def test_offset_user_uses_3d_distance_and_cell_size():
    # One cell apart horizontally at 10 m cells: d^2 = 10^2 + 100^2.
    out = physics.rewards(torch.tensor([[1, 1]]), users_at(3, 3, (2, 1)), PAPER, torch.float64)
    assert out.central.item() == pytest.approx(math.log2(1 + SNR / (100 + 100**2)), rel=1e-9)
    wide = ChannelParams(cell_size_m=20.0, altitude_m=50.0, path_loss_exponent=3.0)
    out = physics.rewards(torch.tensor([[1, 1]]), users_at(3, 3, (2, 2)), wide, torch.float64)
    d = math.sqrt(2 * 20.0**2 + 50.0**2)
    assert out.central.item() == pytest.approx(math.log2(1 + wide.snr_scale / d**3), rel=1e-9)


def test_two_uavs_split_users_by_gain():
    u = users_at(20, 10, (5, 5), (6, 5), (15, 5))
    out = physics.rewards(torch.tensor([[5, 5], [15, 5]]), u, PAPER, torch.float64)
    r1 = math.log2(1 + SNR * (1 / 100**2 + 1 / (100 + 100**2)))
    r2 = math.log2(1 + SNR / 100**2)
    assert out.rate.tolist() == pytest.approx([r1, r2], rel=1e-9)
    assert out.central.item() == pytest.approx(r1 + r2, rel=1e-9)
    assert out.assoc[4, 4].item() == 0 and out.assoc[5, 4].item() == 0
    assert out.assoc[14, 4].item() == 1


def test_collision_gives_penalties_and_keeps_rates():
    u = users_at(20, 10, (5, 5))
    out = physics.rewards(torch.tensor([[5, 5], [5, 5]]), u, PAPER)
    assert out.central.item() == -50.0
    assert out.per_uav.tolist() == [-5.0, -5.0]
    assert out.shared.tolist() == [True, True]
    # Ties in gain go to the lowest UAV index.
    assert out.assoc[4, 4].item() == 0
    assert out.rate[1].item() == 0.0


def test_partial_collision_three_uavs():
    u = users_at(20, 10, (1, 1), (20, 10))
    out = physics.rewards(torch.tensor([[2, 2], [2, 2], [20, 10]]), u, PAPER, torch.float64)
    assert out.central.item() == -50.0
    assert out.per_uav[:2].tolist() == [-5.0, -5.0]
    assert out.per_uav[2].item() == pytest.approx(math.log2(1 + SNR / 100**2), rel=1e-9)


def test_gain_tie_between_distinct_cells_goes_to_lowest_index():
    # User at (3, 1) is equidistant from UAVs at (2, 1) and (4, 1).
    out = physics.rewards(torch.tensor([[4, 1], [2, 1]]), users_at(5, 1, (3, 1)), PAPER)
    assert out.assoc[2, 0].item() == 0
    out = physics.rewards(torch.tensor([[2, 1], [4, 1]]), users_at(5, 1, (3, 1)), PAPER)
    assert out.assoc[2, 0].item() == 0


def test_uav_without_users_has_zero_rate():
    out = physics.rewards(torch.tensor([[1, 1], [9, 9]]), users_at(10, 10, (1, 2)), PAPER)
    assert out.rate[1].item() == 0.0
    assert out.central.item() == pytest.approx(out.rate[0].item())


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_n_uavs_each_above_its_own_user(n):
    cells = torch.tensor([[2 * i + 1, 1] for i in range(n)])
    u = users_at(2 * n, 1, *[(2 * i + 1, 1) for i in range(n)])
    out = physics.rewards(cells, u, PAPER, torch.float64)
    # Every user is nearest its own UAV; the others add nothing to it.
    assert out.assoc.flatten()[::2].tolist() == list(range(n))
    h = [1 / 100**2] * n
    assert out.central.item() == pytest.approx(n * math.log2(1 + SNR * h[0]), rel=1e-9)


def test_float64_on_request_and_batched_shapes():
    cells = torch.tensor([[[1, 1], [3, 3]], [[2, 2], [2, 2]]])  # [2, N=2, 2]
    users = torch.ones(2, 4, 4, dtype=torch.bool)
    out = physics.rewards(cells, users, PAPER, torch.float64)
    assert out.central.dtype == torch.float64 and out.central.shape == (2,)
    assert out.rate.shape == (2, 2) and out.assoc.shape == (2, 4, 4)
    assert out.central[1].item() == -50.0
    assert physics.rewards(cells, users, PAPER).central.dtype == torch.float32


def test_cells_off_grid_are_rejected():
    with pytest.raises(ValueError, match="1-based 4x4 grid"):
        physics.rewards(torch.tensor([[0, 1]]), torch.ones(4, 4, dtype=torch.bool))


def test_params_from_preset_and_validation():
    assert channel_params_from_preset("paper_2uav") == PAPER
    with pytest.raises(ValueError, match="cell_size_m"):
        ChannelParams(cell_size_m=-1.0)


def test_fixed_association_overrides_gains():
    cells = torch.tensor([[1, 1], [5, 1]])
    user_cells = torch.tensor([[1, 1], [5, 1]])
    d2 = physics.squared_cell_distance(cells, user_cells)
    keys = physics.fixed_association_keys(d2, torch.tensor([1, 1]))
    lut = physics.gain_lut(16, PAPER, torch.float64)
    out = physics.evaluate(keys, torch.tensor([True, True]), torch.tensor([0, 4]), lut, PAPER)
    assert out.assoc.tolist() == [1, 1]
    expected = math.log2(1 + SNR * (1 / (16 * 100 + 100**2) + 1 / 100**2))
    assert out.rate.tolist() == pytest.approx([0.0, expected], rel=1e-9)


# ---------------------------------------------------------------- properties
GRID = (6, 5)


@st.composite
def scenes(draw, max_uavs=5):
    n = draw(st.integers(1, max_uavs))
    xs = draw(st.lists(st.integers(1, GRID[0]), min_size=n, max_size=n))
    ys = draw(st.lists(st.integers(1, GRID[1]), min_size=n, max_size=n))
    bits = draw(st.lists(st.booleans(), min_size=GRID[0] * GRID[1], max_size=GRID[0] * GRID[1]))
    cells = torch.tensor(list(zip(xs, ys, strict=True)))
    return cells, torch.tensor(bits).view(*GRID)


@given(scenes(), st.randoms(use_true_random=False))
def test_permuting_uavs_permutes_outputs(scene, rnd):
    cells, users = scene
    perm = list(range(cells.shape[0]))
    rnd.shuffle(perm)
    perm = torch.tensor(perm)
    # Without ties in gain (which go to the lowest index, so depend on the order).
    d2 = physics.squared_cell_distance(cells, torch.nonzero(users) + 1)
    if d2.numel():
        assume(((d2 == d2.min(0).values).sum(0) == 1).all())
    a = physics.rewards(cells, users, PAPER, torch.float64)
    b = physics.rewards(cells[perm], users, PAPER, torch.float64)
    assert torch.allclose(b.rate, a.rate[perm], rtol=1e-12)
    assert torch.equal(b.per_uav, a.per_uav[perm]) or torch.allclose(b.per_uav, a.per_uav[perm])
    assert b.central.item() == pytest.approx(a.central.item(), rel=1e-12)
    # Each user is served at the same distance (the same UAV unless two are equally near).
    served = users.flatten()
    user_cells = torch.nonzero(users) + 1
    da = physics.squared_cell_distance(cells, user_cells)
    db = physics.squared_cell_distance(cells[perm], user_cells)
    cols = torch.arange(user_cells.shape[0])
    assert torch.equal(da[a.assoc.flatten()[served], cols], db[b.assoc.flatten()[served], cols])


@given(scenes())
def test_adding_a_user_never_lowers_the_sum_rate(scene):
    cells, users = scene
    base = physics.rewards(cells, users, PAPER, torch.float64)
    for k in torch.nonzero(~users.flatten()).flatten()[:5]:
        more = users.flatten().clone()
        more[k] = True
        out = physics.rewards(cells, more.view(*GRID), PAPER, torch.float64)
        assert out.rate.sum() >= base.rate.sum() - 1e-9
        if not base.shared.any():
            assert out.central >= base.central - 1e-9


@given(scenes())
def test_outputs_are_finite_and_consistent(scene):
    cells, users = scene
    out = physics.rewards(cells, users, PAPER)
    assert torch.isfinite(out.central).all() and torch.isfinite(out.rate).all()
    assert (out.rate >= 0).all()
    assert torch.equal(out.assoc >= 0, users)
    collided = out.shared.any().item()
    assert (out.central.item() == -50.0) == collided or not collided
    if not collided:
        assert out.central.item() == pytest.approx(out.rate.sum().item(), rel=1e-6)


@given(scenes(), st.integers(0, 1000))
def test_association_is_the_argmax_of_gain(scene, _):
    cells, users = scene
    out = physics.rewards(cells, users, PAPER, torch.float64)
    grid_cells = torch.cartesian_prod(torch.arange(1, GRID[0] + 1), torch.arange(1, GRID[1] + 1))
    gains = physics.channel_gains(cells, grid_cells, PAPER, torch.float64)  # [N, G]
    best = gains.max(0).values
    flat = out.assoc.flatten()
    present = users.flatten()
    chosen = gains[flat[present], torch.nonzero(present).flatten()]
    assert torch.equal(chosen, best[present])
    # Ties resolved to the lowest index among the maximisers.
    first = (gains == best).int().argmax(0)
    assert torch.equal(flat[present], first[present])


@given(
    st.integers(1, 9),
    st.sampled_from([30, 8190, 8191, 2**20, 2**29, 2**30]),
    st.integers(0, 2**31 - 1),
)
def test_association_keys_are_narrowest_and_choose_as_wide_keys(n, d2_max, seed):
    # The narrowest integer type that holds the keys, and the same association as the same
    # keys in int64: the serving UAV (ties to the lowest index) and, where a gain table of
    # that size is reasonable, its gain.
    g = torch.Generator().manual_seed(seed)
    d2 = torch.randint(0, 30, (3, n, 5), generator=g)
    d2[0, 0, 0] = d2_max
    d2[1, :, 1] = 7  # a tie between every UAV
    keys = physics.association_keys(d2)
    top = (d2_max + 2) << max(1, (n - 1).bit_length())
    wanted = torch.int16 if top < 2**15 else torch.int32 if top < 2**31 else torch.int64
    assert keys.dtype == wanted
    assert torch.equal(physics.serving_uav(keys), d2.argmin(-2))
    if d2_max <= 2**13:
        lut = physics.gain_lut(d2_max, PAPER, torch.float64)
        nearest, gain = physics.association(keys, lut)
        wide_nearest, wide_gain = physics.association(keys.long(), lut)
        assert torch.equal(nearest.long(), wide_nearest) and torch.equal(gain, wide_gain)
        assert torch.equal(wide_nearest, d2.argmin(-2))


@given(
    st.integers(1, 9),
    st.integers(1, 6),
    st.sampled_from([torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8]),
    st.integers(0, 2**31 - 1),
)
def test_shared_cells_flags_every_uav_whose_cell_another_holds(n, rows, dtype, seed):
    # Against the definition, for every integer type the cells may come in (few distinct
    # cells, so that rows hold pairs, triples and free UAVs).
    g = torch.Generator().manual_seed(seed)
    cells = torch.randint(0, 4, (rows, n), generator=g).to(dtype)
    shared = physics.shared_cells(cells)
    want = [[sum(int(c == d) for d in row) > 1 for c in row] for row in cells.tolist()]
    assert shared.dtype == torch.bool and shared.tolist() == want


def test_evaluate_broadcasts_draws_against_placements():
    user_cells = torch.tensor([[1, 1], [3, 1], [5, 1]])
    placements = torch.tensor([[[1, 1], [5, 1]], [[2, 1], [3, 1]]])  # [P=2, N=2, 2]
    keys = physics.association_keys(physics.squared_cell_distance(placements, user_cells))
    draws = torch.tensor([[True, False, True], [False, True, True], [True, True, True]])
    lut = physics.gain_lut(16, PAPER, torch.float64)
    cell_index = placements[..., 0] - 1
    out = physics.evaluate(keys, draws[:, None, :], cell_index, lut, PAPER)
    assert out.central.shape == (3, 2)
    for m in range(3):
        for p in range(2):
            one = physics.evaluate(keys[p], draws[m], cell_index[p], lut, PAPER)
            assert out.central[m, p].item() == one.central.item()
            assert torch.equal(out.assoc[m, p], one.assoc)


@given(
    st.integers(1, 4),
    st.integers(1, 5),
    st.integers(1, 6),
    st.integers(0, 2**31 - 1),
    st.booleans(),
)
def test_central_served_is_evaluate_served_central_bit_for_bit(n, p, m, seed, collide):
    # The oracles' eq. (7) alone, broadcasting P placements over M draws, against the full
    # breakdown of each (placement, draw) on its own; collisions included.
    g = torch.Generator().manual_seed(seed)
    c = 7
    cells = torch.randint(0, 30, (p, n), generator=g)
    if collide and n > 1:
        cells[:, 1] = cells[:, 0]
    d2 = torch.randint(0, 40, (p, n, c), generator=g)
    lut = physics.gain_lut(40, PAPER, torch.float64)
    nearest, gain = physics.association(physics.association_keys(d2), lut)  # [P, C]
    draws = torch.rand(m, c, generator=g) < 0.6
    central = physics.central_served(
        nearest.unsqueeze(1), gain.unsqueeze(1), draws, cells.unsqueeze(1), PAPER
    )
    assert central.shape == (p, m) and central.dtype == torch.float64
    for i in range(p):
        for j in range(m):
            one = physics.evaluate_served(nearest[i], gain[i], draws[j], cells[i], PAPER)
            assert central[i, j].item() == one.central.item()
