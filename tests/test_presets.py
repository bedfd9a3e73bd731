"""The presets: the eight-UAV scenario's layout, and every preset's default learner trains."""

import pytest
from torchrl.envs.utils import check_env_specs

from deepnoma.agents import trainability_problems
from deepnoma.config import available_presets, load_config
from deepnoma.envs import UavNomaEnv


def _cells(cluster):
    return {
        (x, y)
        for x in range(cluster.x[0], cluster.x[1] + 1)
        for y in range(cluster.y[0], cluster.y[1] + 1)
    }


def test_n8_uav_layout():
    s = load_config("n8_uav").scenario
    assert (s.grid.nx, s.grid.ny, s.n_uavs) == (64, 32, 8)
    clusters = s.users.clusters
    assert len(clusters) == 8
    seen: set[tuple[int, int]] = set()
    for c in clusters:
        cells = _cells(c)
        assert all(1 <= x <= s.grid.nx and 1 <= y <= s.grid.ny for x, y in cells)
        assert not cells & seen, "clusters overlap"
        seen |= cells
    sizes = {(c.x[1] - c.x[0] + 1, c.y[1] - c.y[0] + 1) for c in clusters}
    assert len(sizes) >= 3
    assert len({c.p for c in clusters}) >= 3
    assert len({tuple(c) for c in s.test_start}) == 8
    assert all(x == s.grid.nx for x, _ in s.test_start)


def test_n8_uav_default_agent_scales():
    cfg = load_config("n8_uav")
    assert cfg.agent in ("idqn", "vdn", "qmix")
    assert trainability_problems(load_config("n8_uav", ["agent=central_q"]))
    assert trainability_problems(load_config("n8_uav", ["agent=dqn"]))


@pytest.mark.parametrize("name", available_presets())
def test_default_agent_is_trainable(name):
    assert trainability_problems(load_config(name)) == []


@pytest.mark.parametrize("agent", ["idqn", "vdn", "qmix"])
def test_n4_uav_has_deep_budgets(agent):
    cfg = load_config("n4_uav", [f"agent={agent}"])
    assert trainability_problems(cfg) == []
    assert cfg.train != load_config("n4_uav", ["agent=decentral_q"]).train
    assert cfg.train.total_frames * 1.0 / 24_000 < 15 * 60  # ~24k env steps/s measured


def test_n8_uav_env_specs():
    check_env_specs(UavNomaEnv("n8_uav", batch_size=2, seed=0))


def test_the_decentral_variant_is_the_paper_with_a_longer_horizon():
    from deepnoma.training.run_dir import learning_differences

    variant, paper = load_config("paper_2uav_decentral"), load_config("paper_2uav")
    assert variant.agent == "independent_q" and variant.scenario == paper.scenario
    for agent in ("independent_q", "decentral_q"):
        a = load_config("paper_2uav_decentral", [f"agent={agent}"])
        b = load_config("paper_2uav", [f"agent={agent}"])
        assert learning_differences(a, b) == [f"agents.{agent}.gamma"]
        assert (a.agent_config.gamma, b.agent_config.gamma) == (0.99, 0.9)
