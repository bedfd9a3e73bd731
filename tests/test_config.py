import hashlib
import json

import pytest
from pydantic import ValidationError

from deepnoma.config import (
    Config,
    ConfigError,
    available_presets,
    config_dir,
    load_config,
    validate_config,
)


@pytest.mark.parametrize("name", available_presets())
def test_every_preset_loads(name):
    cfg = load_config(name)
    assert isinstance(cfg, Config)
    # A preset names its scenario; a variant of a learner's settings (paper_2uav_decentral)
    # keeps its scenario's name, so its runs compare with that scenario's.
    assert name == cfg.scenario.name or name.startswith(f"{cfg.scenario.name}_")
    if name != cfg.scenario.name:
        assert load_config(cfg.scenario.name).scenario == cfg.scenario
    pmap = cfg.scenario.probability_map()
    assert pmap.shape == (cfg.scenario.grid.nx, cfg.scenario.grid.ny)
    assert 0 < pmap.max() <= 1


def test_presets_folder_holds_the_required_presets():
    assert {"paper_2uav", "n4_uav"} <= set(available_presets())
    assert config_dir().name == "configs"


def test_paper_preset_is_the_paper():
    s = load_config("paper_2uav").scenario
    assert (s.grid.nx, s.grid.ny, s.n_uavs, s.n_actions) == (20, 10, 2, 4)
    assert s.channel.tx_power_dbm == 23.0 and s.channel.noise_dbm == -80.0
    assert s.channel.altitude_m == 100.0 and s.channel.path_loss_exponent == 2.0
    assert s.channel.collision_penalty == -50.0 and s.channel.local_collision_penalty == -5.0
    assert [(c.x, c.y, c.p) for c in s.users.clusters] == [
        ([4, 6], [3, 7], 0.7),
        ([14, 16], [3, 7], 0.7),
    ]
    assert s.test_start == [[20, 5], [20, 6]] and s.start is None
    assert int((s.probability_map() > 0).sum()) == 30


def test_n4_preset():
    s = load_config("n4_uav").scenario
    assert (s.grid.nx, s.grid.ny, s.n_uavs, len(s.users.clusters)) == (40, 20, 4, 4)
    assert all(c.p == 0.7 for c in s.users.clusters)


def test_defaults_equal_the_paper_preset():
    assert validate_config({}).scenario.channel == load_config("paper_2uav").scenario.channel


def test_overrides_apply_with_types():
    overrides = ["scenario.n_uavs=3", "scenario.test_start=null", "scenario.hover=true", "seed=4"]
    cfg = load_config("paper_2uav", overrides)
    assert cfg.scenario.n_uavs == 3 and cfg.scenario.n_actions == 5 and cfg.seed == 4
    cfg = load_config("paper_2uav", ["scenario.start=[[1,1],[2,2]]"])
    assert cfg.scenario.start == [[1, 1], [2, 2]]


@pytest.mark.parametrize(
    ("overrides", "fragments"),
    [
        (["scenario.grid.nxx=3"], ["scenario.grid.nxx", "unknown key", "did you mean 'nx'"]),
        (["scenario.chanel.altitude_m=3"], ["scenario.chanel", "did you mean 'channel'"]),
        (["sed=1"], ["sed", "did you mean 'seed'"]),
        (["scenario.n_uavs=four"], ["scenario.n_uavs", "'four'", "valid integer"]),
        (["scenario.hover=3"], ["scenario.hover", "3", "boolean"]),
        (["scenario.users.clusters.0.p=1.5"], ["clusters.0.p", "1.5", "less than or equal to 1"]),
        (["scenario.users.clusters.1.x=[19,21]"], ["clusters.1", "off the 20x10 grid"]),
        (["scenario.n_uavs=201"], ["n_uavs=201", "200 cells"]),
        (["scenario.grid.nx=0"], ["scenario.grid.nx", "greater than 0"]),
        (
            ["scenario.channel.cell_size_m=-2.0"],
            ["cell_size_m", "-2.0", "greater than or equal to 0.001"],
        ),
        (["scenario.episode_length=0"], ["episode_length", "greater than 0"]),
        (["scenario.start=[[1,1],[1,1]]"], ["start=[[1, 1], [1, 1]]", "two UAVs in one cell"]),
        (["scenario.start=[[1,1]]"], ["start gives 1 cells", "n_uavs=2"]),
        (["scenario.test_start=[[21,1],[1,1]]"], ["test_start.0=[21, 1]", "off the"]),
        (["scenario.users.clusters.0.x=[6,4]"], ["clusters.0", "[6, 4] is empty"]),
        (["scenario.users.clusters.1.x=[5,7]"], ["overlaps", "(5, 3)"]),
        (["seed=-1"], ["seed", "-1", "greater than or equal to 0"]),
        (["runtime.threads=0"], ["runtime.threads", "greater than 0"]),
    ],
)
def test_bad_configs_fail_with_key_value_and_fix(overrides, fragments):
    with pytest.raises(ConfigError) as err:
        load_config("paper_2uav", overrides)
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, msg


def test_unknown_preset_suggests_the_closest():
    with pytest.raises(ConfigError, match=r"did you mean 'paper_2uav'.*available: .*n4_uav"):
        load_config("paper_2uv")


def test_bad_override_syntax():
    with pytest.raises(ConfigError, match=r"key\.sub=value"):
        load_config("paper_2uav", ["scenario.n_uavs"])


def test_unknown_key_inside_a_yaml_file(tmp_path):
    (tmp_path / "bad.yaml").write_text("scenario:\n  grid: {nx: 4, ny: 4, nz: 2}\n")
    with pytest.raises(ConfigError, match=r"scenario\.grid\.nz: unknown key"):
        load_config("bad", config_dir=tmp_path)


def test_prob_map_shape_is_checked(tmp_path):
    (tmp_path / "pm.yaml").write_text(
        "scenario:\n  grid: {nx: 2, ny: 2}\n  n_uavs: 1\n  users: {prob_map: [[0.1, 0.2]]}\n"
    )
    with pytest.raises(ConfigError, match="prob_map has shape 1x"):
        load_config("pm", config_dir=tmp_path)
    (tmp_path / "pm.yaml").write_text(
        "scenario:\n  grid: {nx: 2, ny: 2}\n  n_uavs: 1\n"
        "  users: {prob_map: [[0.1, 0.2], [0.0, 1.0]]}\n"
    )
    s = load_config("pm", config_dir=tmp_path).scenario
    assert s.probability_map()[1, 1].item() == 1.0


def test_presets_can_tune_the_budget_per_agent(tmp_path):
    (tmp_path / "p.yaml").write_text(
        "agent: central_q\ntrain: {envs: 512, total_frames: 1000}\n"
        "train_per_agent:\n  decentral_q: {envs: 8}\n"
    )
    assert load_config("p", config_dir=tmp_path).train.envs == 512
    cfg = load_config("p", ["agent=decentral_q"], config_dir=tmp_path)
    assert (cfg.train.envs, cfg.train.total_frames) == (8, 1000)
    cfg = load_config("p", ["agent=decentral_q", "train.envs=3"], config_dir=tmp_path)
    assert cfg.train.envs == 3
    (tmp_path / "q.yaml").write_text("train_per_agent:\n  dqnn: {envs: 8}\n")
    with pytest.raises(
        ConfigError,
        match=r"train_per_agent\.dqnn is not a registered learner; did you mean 'dqn'\? "
        r"choose from \['central_q'",
    ):
        load_config("q", config_dir=tmp_path)


def test_the_learner_sections_are_the_registered_ones_and_dump_as_before():
    """The sections come from the registry, in the order of the fields AgentsConfig once had.

    Their dump is what it was when they were fields, so run folders' config hashes and saved
    configs are unchanged: the digest below is that of the hand-written AgentsConfig's dump.
    """
    cfg = load_config("paper_2uav")
    agents = cfg.model_dump()["agents"]
    first = ["central_q", "decentral_q", "independent_q", "linear_sarsa", "dqn", "idqn"]
    assert list(agents)[:8] == [*first, "vdn", "qmix"]
    # Learners added since come after them; a run's hash holds its own section alone
    # (deepnoma.training.run_dir.config_hash), so theirs change no older run's.
    later_learners = [
        "linear_q",
        "greedy_gq",
        "gradient_mc",
        "semi_gradient_td",
        "n_step_td",
        "lstd",
        "off_policy_td",
        "off_policy_n_step_td",
        "gtd2",
        "tdc",
        "emphatic_td",
    ]
    assert list(agents)[8:] == later_learners
    for name in later_learners:
        del agents[name]
    # Keys added since (the deep learners' demand-map encoder) default to what older runs did.
    later = {"encoder": "mlp", "encoder_features": 32}
    for name in ("dqn", "idqn", "vdn", "qmix"):
        assert {k: agents[name].pop(k) for k in later} == later
    assert agents["linear_sarsa"].pop("n_steps") == 1  # n-step Sarsa, one step as before
    digest = hashlib.sha256(json.dumps(agents, sort_keys=True).encode()).hexdigest()
    assert digest == "44de3b1644f2fa523a44887e2217c249e6fd9677ecb3a50e718839ec74d1f75d"
    assert Config.model_validate(cfg.model_dump()) == cfg
    assert Config.model_validate({"agents": {"dqn": {"lr": 0.5}}}).agents.dqn.lr == 0.5
    with pytest.raises(ValidationError, match="frozen"):
        cfg.agents.dqn = cfg.agents.idqn
    with pytest.raises(ValidationError, match="frozen"):
        cfg.agents.dqn.lr = 0.5


def test_planned_frames_round_up_to_whole_batches():
    cfg = load_config("paper_2uav")
    assert (cfg.frames_per_batch, cfg.planned_frames) == (1024 * 40, 30_023_680)
    # A sequential run's batch is T slots of its one copy (an update after each of them).
    seq = load_config(
        "tiny_1uav",
        ["agents.central_q.mode=sequential", "train.envs=1", "train.total_frames=10"],
    )
    assert (seq.steps_per_batch, seq.frames_per_batch, seq.planned_frames) == (40, 40, 40)
