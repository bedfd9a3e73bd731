"""State features of joint states (deepnoma.approx.features)."""

import math

import pytest
import torch

from deepnoma.approx.features import (
    FourierBasis,
    PolynomialBasis,
    RadialBasis,
    StateAggregation,
    StateFeatures,
    TileCoding,
    feature_matrix,
    joint_cells,
    normalized_coordinates,
)
from deepnoma.config import load_config
from deepnoma.envs.simulator import NomaSimulator


def test_joint_cells_and_coordinates_follow_the_simulator():
    sim = NomaSimulator(load_config("small_2uav").scenario, 64, seed=1)
    assert torch.equal(joint_cells(sim.n_cells, 2), sim.joint_states())
    coords = normalized_coordinates(sim.index, sim.nx, sim.ny)
    torch.testing.assert_close(coords.float(), sim.global_state())


def test_state_aggregation():
    table = StateAggregation(5, 5, 2, 1, 1)  # every joint state its own group: the table
    every = joint_cells(25, 2)
    assert table.n_features == 625
    assert torch.equal(table.active(every).squeeze(-1), torch.arange(625))
    agg = StateAggregation(5, 5, 2, width=2, height=3)  # 3 x 2 blocks per UAV
    assert agg.n_blocks == 6 and agg.n_features == 36
    # UAV 1 at 0-based (4, 4): block 2 * 2 + 1 = 5; UAV 2 at (0, 2): block 0.
    cells = torch.tensor([[4 * 5 + 4, 0 * 5 + 2]])
    assert agg.active(cells).tolist() == [[5 * 6 + 0]]
    dense = agg.features(every)
    assert dense.shape == (625, 36) and bool((dense.sum(-1) == 1).all())
    with pytest.raises(ValueError, match="larger blocks"):
        StateAggregation(20, 10, 4, 1, 1)


def test_tile_coding_is_the_linear_sarsa_state_features():
    tiles = TileCoding(6, 3, 2, tile_width=2, n_tilings=2, relative_clip=2)
    ref = StateFeatures(6, 3, 2, "tiles", 2, 2, 2, 0)
    every = joint_cells(18, 2)
    assert torch.equal(tiles.active(every), ref.active(every))
    dense = feature_matrix(tiles)
    assert dense.shape == (324, ref.n_features)
    assert bool((dense.sum(-1) == ref.n_active).all())
    assert torch.equal(
        dense.nonzero()[:, 1].view(324, -1).sort(-1).values, ref.active(every).sort(-1).values
    )


def test_polynomial_fourier_and_radial_bases():
    # One UAV on a 3 x 2 grid: s = (x / 2, y / 1).
    poly = PolynomialBasis(3, 2, 1, order=1)
    assert poly.exponents.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]
    cell = torch.tensor([[1 * 2 + 1]])  # 0-based (1, 1): s = (0.5, 1)
    assert poly.features(cell).tolist() == [[1.0, 1.0, 0.5, 0.5]]
    assert PolynomialBasis(3, 2, 1, order=3, max_degree=2).n_features == 6
    fourier = FourierBasis(3, 2, 1, order=1)
    want = [
        math.cos(math.pi * (0.5 * cx + 1.0 * cy)) for cx, cy in [(0, 0), (0, 1), (1, 0), (1, 1)]
    ]
    torch.testing.assert_close(fourier.features(cell)[0], torch.tensor(want, dtype=torch.float64))
    rbf = RadialBasis(3, 2, 1, per_axis=3)
    assert rbf.n_features == 9 and rbf.sigma == 0.5
    f = rbf.features(torch.tensor([[0]]))[0]  # s = (0, 0), the first center
    assert f[0] == 1.0
    torch.testing.assert_close(
        f[1], torch.tensor(math.exp(-(0.5**2) / (2 * 0.25)), dtype=torch.float64)
    )
    custom = RadialBasis(3, 2, 1, centers=torch.tensor([[0.5, 1.0]]), sigma=0.1)
    assert custom.features(cell).tolist() == [[1.0]]


def test_tabulated_features_equal_the_computed_ones():
    for fmap in (
        PolynomialBasis(5, 5, 2, order=2),
        FourierBasis(5, 5, 2, order=2),
        RadialBasis(5, 5, 2, per_axis=2),
    ):
        assert fmap._table is not None
        every = joint_cells(25, 2)
        direct = fmap._compute(normalized_coordinates(every, 5, 5))
        torch.testing.assert_close(fmap.features(every), direct, rtol=0, atol=1e-14)
        some = every[torch.tensor([[3, 600], [17, 42]])]  # [2, 2, N] batches keep their shape
        assert fmap.features(some).shape == (2, 2, fmap.n_features)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="too many"):
        FourierBasis(20, 10, 4, order=4)
    with pytest.raises(ValueError, match="integer flat cells"):
        PolynomialBasis(3, 2, 1, order=1).features(torch.tensor([[0.5]]))
    with pytest.raises(ValueError, match="sigma"):
        RadialBasis(3, 2, 1, sigma=0.0)
