"""Bad configs are ConfigErrors naming the key or file, the value and the fix (issue 8).

Physical bounds that keep the float32 rewards finite, impossible user models, learners that make
no sense for the scenario, names that would leave ``runs/``, YAML errors with their line,
``config=`` paths, whole-number floats for counts, and damaged saved configs.
"""

from __future__ import annotations

import contextlib
import math
import signal
from pathlib import Path

import pytest
import torch
from hypothesis import example, given
from hypothesis import strategies as st
from pydantic import ValidationError

from deepnoma.agents import trainability_problems
from deepnoma.config import (
    AGENT_NAMES,
    Config,
    ConfigError,
    config_dir,
    load_config,
    validate_complete_config,
)
from deepnoma.config.schema import GridConfig
from deepnoma.physics import ChannelParams, gain_of_distance, rate_of_gain, rewards

ROOT = Path(__file__).resolve().parents[1]
F32_MAX = float(torch.finfo(torch.float32).max)


def _error(preset: str, overrides: list[str], **kwargs) -> str:
    with pytest.raises(ConfigError) as err:
        load_config(preset, overrides, **kwargs)
    return str(err.value)


# ----------------------------------------------------------------------------- physical bounds
@pytest.mark.parametrize(
    ("override", "fragments"),
    [
        ("tx_power_dbm=400", ["scenario.channel.tx_power_dbm = 400", "less than or equal to 100"]),
        ("tx_power_dbm=1e6", ["tx_power_dbm = 1000000.0", "less than or equal to 100"]),
        ("noise_dbm=-1e6", ["noise_dbm = -1000000.0", "greater than or equal to -200"]),
        ("altitude_m=1e-300", ["altitude_m = 1e-300", "greater than or equal to 0.001"]),
        ("altitude_m=1e6", ["altitude_m = 1000000.0", "less than or equal to 100000"]),
        ("cell_size_m=1e-9", ["cell_size_m = 1e-09", "greater than or equal to 0.001"]),
        ("path_loss_exponent=11.0", ["path_loss_exponent = 11.0", "less than or equal to 10"]),
        ("collision_penalty=5.0", ["collision_penalty = 5.0", "less than or equal to 0"]),
        ("local_collision_penalty=-1e9", ["local_collision_penalty", "greater than or equal"]),
    ],
)
def test_channel_values_outside_their_range_are_refused(override, fragments):
    msg = _error("paper_2uav", [f"scenario.channel.{override}"])
    for fragment in fragments:
        assert fragment in msg, msg


def test_a_combination_that_overflows_float32_is_refused():
    # Each value in range, together 23 + 80 + 300 = 403 dB of peak SNR per user.
    msg = _error(
        "paper_2uav",
        ["scenario.channel.altitude_m=0.001", "scenario.channel.path_loss_exponent=10.0"],
    )
    assert "scenario.channel: P/sigma^2 * altitude_m^-path_loss_exponent = 403.0 dB" in msg
    assert "above 322.1 dB" in msg and "overflow float32" in msg
    assert "lower tx_power_dbm or path_loss_exponent, or raise noise_dbm or altitude_m" in msg


def _limit_db() -> float:
    return 10 * math.log10(F32_MAX / 2 / ChannelParams.MAX_USERS)


def test_the_worst_case_at_the_bound_stays_finite_on_the_largest_grid():
    """The most SNR the bound accepts, for the 2^20 users of the largest grid."""
    assert GridConfig(nx=1024, ny=1024).n_cells == ChannelParams.MAX_USERS
    with pytest.raises(ValidationError, match="1049600 cells is above 1048576"):
        GridConfig(nx=1025, ny=1024)
    # The largest P/sigma^2 (300 dB) at 10 cm: the exponent that puts the peak on the bound.
    alpha = (_limit_db() - 300.0) / 10.0 - 1e-4
    geometry = dict(tx_power_dbm=100.0, noise_dbm=-200.0, altitude_m=0.1, cell_size_m=0.001)
    params = ChannelParams(path_loss_exponent=alpha, **geometry)
    with pytest.raises(ValidationError, match="overflow float32"):
        ChannelParams(path_loss_exponent=alpha + 2e-4, **geometry)
    # The bound's worst case: every user right below the UAV, its gain summed in float32.
    peak = gain_of_distance(torch.tensor(0), params, torch.float32)
    worst = rate_of_gain(peak * ChannelParams.MAX_USERS, params)
    assert torch.isfinite(worst) and 126.99 < float(worst) <= 127.0  # log2(max / 2)
    # What the geometry allows: 1 mm cells, every cell of the grid with a user.
    users = torch.ones(1024, 1024, dtype=torch.bool)
    out = rewards(torch.tensor([[512, 512]]), users, params)
    assert torch.isfinite(out.rate).all() and torch.isfinite(out.central).all()
    assert 100.0 < float(out.rate[0]) < float(worst)


@given(
    tx=st.floats(-100.0, 100.0),
    noise=st.floats(-200.0, 100.0),
    log_altitude=st.floats(-3.0, 5.0),
    log_cell=st.floats(-3.0, 5.0),
    alpha=st.floats(0.0, 10.0, exclude_min=True),
    penalty=st.floats(-1e6, 0.0),
)
# Out of range (accepted before the bounds: NaN and infinite rewards).
@example(tx=400.0, noise=-80.0, log_altitude=2.0, log_cell=1.0, alpha=2.0, penalty=-50.0)
@example(tx=23.0, noise=-80.0, log_altitude=-300.0, log_cell=1.0, alpha=2.0, penalty=-50.0)
@example(tx=23.0, noise=-80.0, log_altitude=2.0, log_cell=1.0, alpha=2.0, penalty=1e300)
# Every value in range: just below the combined bound (322.1 dB), and far above it.
@example(tx=100.0, noise=-200.0, log_altitude=-1.0, log_cell=-3.0, alpha=2.2, penalty=-1e6)
@example(tx=100.0, noise=-200.0, log_altitude=-3.0, log_cell=-3.0, alpha=10.0, penalty=0.0)
def test_any_accepted_channel_gives_finite_float32_rewards(
    tx, noise, log_altitude, log_cell, alpha, penalty
):
    try:
        params = ChannelParams(
            tx_power_dbm=tx,
            noise_dbm=noise,
            altitude_m=10.0**log_altitude,
            cell_size_m=10.0**log_cell,
            path_loss_exponent=alpha,
            collision_penalty=penalty,
            local_collision_penalty=penalty,
        )
    except ValidationError:
        return  # refused: nothing to compute
    # A 4x3 grid: every cell holds a user (the closest distances, all users served), and a lone
    # user in the far corner (the farthest distance); UAVs apart and sharing a cell.
    full = torch.ones(4, 3, dtype=torch.bool)
    corner = torch.zeros(4, 3, dtype=torch.bool)
    corner[0, 0] = True
    cells = torch.tensor([[[1, 1], [4, 3]], [[4, 3], [4, 3]], [[2, 2], [3, 2]]])
    for users in (full, corner):
        out = rewards(cells, users.expand(3, 4, 3), params, dtype=torch.float32)
        for name in ("central", "per_uav", "rate"):
            value = getattr(out, name)
            assert value.dtype == torch.float32
            assert torch.isfinite(value).all(), (name, params, value)


# ----------------------------------------------------------------------------- budgets and users
@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        (".inf", "= inf: Input should be a finite number"),
        ("1e300", "= 1e+300: Input should be less than or equal to 1048576"),
    ],
)
def test_max_table_mib_is_finite_and_bounded(value, fragment):
    assert f"train.max_table_mib {fragment}" in _error(
        "paper_2uav", [f"train.max_table_mib={value}"]
    )


@pytest.mark.parametrize("key", ["agents.dqn.lr", "agents.vdn.max_grad_norm"])
def test_every_float_must_be_finite(key):
    assert f"{key} = inf: Input should be a finite number" in _error("tiny_2uav", [f"{key}=.inf"])


def test_an_empty_user_model_is_refused():
    msg = _error("paper_2uav", ["scenario.users.clusters=[]"])
    assert "scenario.users: no user can ever appear (no clusters): give a cluster with p > 0" in msg


def test_every_cluster_at_p_zero_is_refused():
    msg = _error(
        "paper_2uav", ["scenario.users.clusters.0.p=0.0", "scenario.users.clusters.1.p=0.0"]
    )
    assert "no user can ever appear (every cluster at p=0): give a cluster with p > 0" in msg


def test_an_all_zero_probability_map_is_refused():
    msg = _error(
        "tiny_1uav",
        ["scenario.users.clusters=[]", f"scenario.users.prob_map={[[0.0] * 5] * 5}"],
    )
    assert "no user can ever appear: give prob_map a cell with p > 0" in msg


def test_the_default_users_are_the_papers_and_must_fit_the_grid(tmp_path):
    assert Config().scenario.users == load_config("paper_2uav").scenario.users
    (tmp_path / "nousers.yaml").write_text("scenario:\n  grid: {nx: 5, ny: 5}\n  n_uavs: 1\n")
    msg = _error("nousers", [], config_dir=tmp_path)
    assert "users is not given, and the default users (the paper's two clusters) lie off" in msg
    assert "give users.clusters for this grid" in msg


# ----------------------------------------------------------------------------- learner vs scenario
def test_value_factorization_needs_several_uavs_and_the_others_do_not():
    """VDN and QMIX factorize nothing with one UAV; the independent learners are plain ones."""
    for agent in AGENT_NAMES:
        problems = trainability_problems(load_config("tiny_1uav", [f"agent={agent}"]))
        if agent in ("vdn", "qmix"):
            assert problems == [
                f"agent={agent} factorizes a team value over several UAVs; with "
                "scenario.n_uavs=1 there is nothing to factorize: use agent=dqn (or idqn) for "
                "one UAV, or set scenario.n_uavs >= 2"
            ]
        else:
            assert problems == [], agent
        assert trainability_problems(load_config("tiny_2uav", [f"agent={agent}"])) == [], agent


# ----------------------------------------------------------------------------- names in paths
@pytest.mark.parametrize("name", ["../../etc", ".hidden", "a/b", "x" * 65, "", "my run", "é"])
def test_scenario_names_must_be_plain(name):
    msg = _error("tiny_2uav", [f"scenario.name='{name}'"])
    assert f"scenario.name: name={name!r} is not a plain name" in msg
    assert "letters, digits, '_', '-' and '.' (not first), at most 64 characters" in msg
    for plain in ("my-scenario.v2", "x" * 64, "_a", "2uav"):
        assert load_config("tiny_2uav", [f"scenario.name={plain}"]).scenario.name == plain


# ----------------------------------------------------------------------------- YAML errors
def test_a_broken_preset_names_the_file_and_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("scenario:\n  grid: {nx: 5, ny: 5}\n  start: [[1, 1], [2\nseed: 1\n")
    msg = _error("broken", [], config_dir=tmp_path)
    assert msg.startswith(f"preset {path} is not valid YAML: line 4, column 5: "), msg
    # PyYAML's own words differ between its C and Python parsers; the marks do not.
    assert (
        "expected ',' or ']'" in msg
        and "(while parsing a flow sequence at line 3, column 19)" in msg
    )


def test_a_duplicate_key_is_an_error_with_its_line(tmp_path):
    (tmp_path / "dup.yaml").write_text("seed: 1\ntrain:\n  envs: 4\n  envs: 8\n")
    msg = _error("dup", [], config_dir=tmp_path)
    assert "line 4, column 3: found duplicate key envs" in msg
    assert "a key may appear only once in a mapping" in msg


@pytest.mark.parametrize("text", ["5\n", "- a\n- b\n"])
def test_the_top_level_must_be_a_mapping(tmp_path, text):
    path = tmp_path / "flat.yaml"
    path.write_text(text)
    msg = _error("flat", [], config_dir=tmp_path)
    assert msg == (
        f"preset {path} must hold a mapping (key: value lines such as `seed: 0`) at its top "
        "level, not a list or a single value"
    )


def _alias_bomb(levels: int = 9, width: int = 9) -> list[str]:
    """An alias chain: ``width ** levels`` values once expanded, from a few lines of text."""
    lines = [f"a0: &a0 [{', '.join(['1'] * width)}]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]" for i in range(1, levels)]
    return lines


@contextlib.contextmanager
def _within(seconds: int):
    """Fail (rather than hang) when the block runs longer than ``seconds``."""

    def late(signum, frame):
        raise AssertionError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("where", ["unused", "scenario.start"])
def test_an_alias_bomb_is_refused_before_its_tree_is_built(tmp_path, where):
    bomb = _alias_bomb()
    if where == "unused":
        text = "\n".join(["x:", *(f"  {line}" for line in bomb), "seed: 0"])
    else:
        text = "\n".join(["x:", *(f"  {line}" for line in bomb), "scenario:", "  start: *a8"])
    path = tmp_path / "bomb.yaml"
    path.write_text(text + "\n")
    with _within(20):
        msg = _error(str(path), [])
    assert msg == (
        f"config {path} expands to more than 4,194,304 values once its aliases (*name) are "
        "expanded: a config cannot be that large; fix it"
    )
    # The same rule for an override's value, and for a value nested thousands deep.
    with _within(20):
        msg = _error("tiny_2uav", ["seed={" + ", ".join(bomb) + "}"])
    assert "override seed= expands to more than 4,194,304 values" in msg, msg
    deep = _error("tiny_2uav", ["seed=" + "[" * 5000 + "]" * 5000])
    assert deep.startswith("override seed= nests lists or mappings more than 100 deep"), deep
    # Aliases within the bounds are YAML as usual.
    (tmp_path / "ok.yaml").write_text(
        "scenario:\n  name: tiny_2uav\n  grid: &g {nx: 5, ny: 5}\n  n_uavs: 2\n"
        "  test_start: &s [[5, 1], [5, 2]]\n  start: *s\n"
        "  users: {clusters: [{x: [2, 2], y: [2, 2], p: 1.0}]}\n"
    )
    assert load_config(str(tmp_path / "ok.yaml")).scenario.start == [[5, 1], [5, 2]]


@pytest.mark.parametrize("text", ["", "\n", "# only a comment\n", "{}\n"])
def test_an_empty_config_file_is_refused_not_the_defaults(tmp_path, text):
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    msg = _error(str(path), [])
    assert msg.startswith(f"config {path} holds no keys (it is empty, or only comments)"), msg


def test_a_control_character_is_a_yaml_error(tmp_path):
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"seed: 1\x00\n")
    msg = _error(str(path), [])
    assert msg.startswith(f"config {path} is not valid YAML:") and "#x0000" in msg


def test_an_unparsable_override_is_a_config_error():
    msg = _error("tiny_2uav", ["scenario.start=[[1,1],[2"])
    assert msg.startswith("cannot parse the value of override 'scenario.start=[[1,1],[2': "), msg
    assert "expected ',' or ']'" in msg and "(while parsing a flow sequence)" in msg
    assert "example: scenario.start=[[1,1],[2,2]]" in msg


# ----------------------------------------------------------------------------- config= paths
def _own_config(folder: Path, name: str = "mine.yaml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(
        "scenario:\n  name: mine\n  grid: {nx: 4, ny: 4}\n  n_uavs: 1\n"
        "  users: {clusters: [{x: [2, 2], y: [2, 2], p: 1.0}]}\n  test_start: [[4, 4]]\n"
    )
    return path


@pytest.mark.parametrize("suffix", [".yaml", ".yml"])
def test_config_may_be_a_path_with_or_without_its_extension(tmp_path, suffix):
    path = _own_config(tmp_path / "own", f"mine{suffix}")
    assert load_config(str(path)).scenario.name == "mine"
    assert load_config(str(path.with_suffix(""))).scenario.name == "mine"


def test_config_may_be_a_relative_path(tmp_path, monkeypatch):
    _own_config(tmp_path / "own")
    monkeypatch.chdir(tmp_path)
    assert load_config("own/mine.yaml").scenario.grid.nx == 4
    assert load_config("./own/mine").scenario.grid.nx == 4
    (tmp_path / "local.yaml").write_text("seed: 7\n")
    assert load_config("local.yaml").seed == 7  # a bare file name with its extension
    assert load_config("tiny_2uav.yaml").scenario.name == "tiny_2uav"  # else the preset's


def test_a_missing_config_file_names_the_path(tmp_path):
    missing = tmp_path / "nowhere" / "my.yaml"
    msg = _error(str(missing), [])
    assert msg.startswith(f"config={str(missing)!r}: no such file {missing};"), msg
    assert "tiny_2uav" in msg  # and lists the presets
    msg = _error(str(missing.with_suffix("")), [])
    assert f"no such file {missing} or {missing.with_suffix('.yml')}" in msg


def test_a_folder_is_not_a_config_file(tmp_path):
    msg = _error(str(tmp_path), [])
    assert f"config={str(tmp_path)!r} is a folder" in msg
    assert f"DEEPNOMA_CONFIG_DIR={tmp_path} and config=NAME" in msg


def test_a_users_own_preset_folder(tmp_path, monkeypatch):
    _own_config(tmp_path)
    monkeypatch.setenv("DEEPNOMA_CONFIG_DIR", str(tmp_path))
    assert config_dir() == tmp_path
    assert load_config("mine").scenario.name == "mine"
    msg = _error("tiny_2uav", [])
    assert f"no preset tiny_2uav.yaml in {tmp_path}; available: mine;" in msg
    monkeypatch.setenv("DEEPNOMA_CONFIG_DIR", str(tmp_path / "absent"))
    assert f"the preset folder {tmp_path / 'absent'} does not exist" in _error("mine", [])


# ----------------------------------------------------------------------------- whole numbers
def test_integral_floats_are_accepted_for_counts(tmp_path):
    cfg = load_config(
        "tiny_2uav",
        ["train.total_frames=2e7", "train.envs=16.0", "seed=3.0", "agents.dqn.hidden=[6.4e1]"],
    )
    assert (cfg.train.total_frames, cfg.train.envs, cfg.seed) == (20_000_000, 16, 3)
    assert type(cfg.train.total_frames) is int and cfg.agents.dqn.hidden == [64]
    (tmp_path / "floats.yaml").write_text("train: {total_frames: 3.0e7, envs: 2e2}\nseed: 1e1\n")
    cfg = load_config("floats", config_dir=tmp_path)
    assert (cfg.train.total_frames, cfg.train.envs, cfg.seed) == (30_000_000, 200, 10)
    assert type(cfg.seed) is int


@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("train.total_frames=2.5", "train.total_frames: 2.5 is not a whole number"),
        ("train.envs=.inf", "train.envs: inf is not a whole number"),
        ("seed=1e20", "seed: 1e+20 is too large to be exact as a float"),
    ],
)
def test_counts_stay_strict_otherwise(override, fragment):
    assert fragment in _error("tiny_2uav", [override])
    # Strings, bools and cell coordinates are still refused as before.
    for other, refused in [
        ("train.total_frames='5'", "train.total_frames = '5': Input should be a valid integer"),
        ("train.envs=true", "train.envs = True: Input should be a valid integer"),
        ("scenario.start=[[1.0,1.0],[2.0,2.0]]", "scenario.start.0.0 = 1.0: Input should be"),
    ]:
        assert refused in _error("tiny_2uav", [other])


def test_train_help_example_is_accepted():
    from deepnoma.commands import train

    assert "train.total_frames=2e7" in train.__doc__  # what `train.py --help` prints
    assert load_config("tiny_2uav", ["train.total_frames=2e7"]).train.total_frames == 20_000_000


# ----------------------------------------------------------------------------- saved configs
def _leaf_keys(tree, prefix=""):
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _leaf_keys(value, f"{prefix}{key}.")
    elif isinstance(tree, list) and tree and all(isinstance(v, dict) for v in tree):
        for i, value in enumerate(tree):
            yield from _leaf_keys(value, f"{prefix}{i}.")
    else:
        yield prefix[:-1]


def _without(tree, dotted):
    import copy

    tree = copy.deepcopy(tree)
    node, *path, last = [tree, *dotted.split(".")]
    for part in path:
        node = node[int(part)] if isinstance(node, list) else node[part]
    del node[last]
    return tree


def test_a_complete_saved_config_validates():
    cfg = load_config("n4_uav")
    assert validate_complete_config(cfg.model_dump(), "runs/x/config.yaml") == cfg


def test_every_missing_key_of_a_saved_config_is_named():
    dump = load_config("tiny_2uav").model_dump()
    keys = list(_leaf_keys(dump))
    assert "scenario.users.clusters.1.p" in keys and "agents.qmix.epsilon.kind" in keys
    for key in keys:
        with pytest.raises(ConfigError) as err:
            validate_complete_config(_without(dump, key), "run/config.yaml")
        assert str(err.value).startswith(
            f"run/config.yaml is damaged or incomplete: missing keys {key}; "
        ), key


def test_a_truncated_saved_config_lists_what_is_missing():
    dump = load_config("tiny_2uav").model_dump()
    truncated = {"scenario": {"name": "tiny_2uav", "grid": dump["scenario"]["grid"]}}
    with pytest.raises(ConfigError) as err:
        validate_complete_config(truncated, "r/config.yaml")
    msg = str(err.value)
    assert msg.startswith(
        "r/config.yaml is damaged or incomplete: missing keys scenario.n_uavs, scenario.channel, "
        "scenario.users, scenario.hover, scenario.episode_length, scenario.start, "
        "scenario.test_start, scenario.observation, agent, agents, train, eval and "
    ), msg
    assert "restore the file or start a new run" in msg
    for data, kind in ((None, "it is empty"), ([1, 2], "it is a list, not a mapping")):
        with pytest.raises(ConfigError, match=f"r/config.yaml is damaged or incomplete: {kind}"):
            validate_complete_config(data, "r/config.yaml")


def test_a_complete_but_invalid_saved_config_gets_the_validation_message():
    dump = load_config("tiny_2uav").model_dump()
    dump["scenario"]["n_uavs"] = 0
    with pytest.raises(ConfigError, match=r"invalid r\.yaml:\n  scenario\.n_uavs = 0"):
        validate_complete_config(dump, "r.yaml")


# ----------------------------------------------------------------------------- through train.py
def _refused(run_script, tmp_path: Path, *args: str) -> str:
    # A tiny budget, should the refusal ever fail and the run start.
    budget = ("train.total_frames=640", "train.progress=false", "eval.draws=2")
    out = run_script(str(ROOT / "train.py"), *args, *budget, cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr
    assert not (tmp_path / "runs").exists()
    return out.stderr


def test_train_py_refuses_a_name_that_leaves_runs(tmp_path, run_script):
    err = _refused(run_script, tmp_path, "config=tiny_2uav", "scenario.name=../../etc")
    assert "scenario.name: name='../../etc' is not a plain name" in err
    assert not (tmp_path.parent / "etc").exists()


def test_train_py_refuses_impossible_physics(tmp_path, run_script):
    err = _refused(run_script, tmp_path, "config=tiny_2uav", "scenario.channel.tx_power_dbm=400")
    assert "scenario.channel.tx_power_dbm = 400: Input should be less than or equal to 100" in err


def test_train_py_refuses_an_unparsable_override(tmp_path, run_script):
    err = _refused(run_script, tmp_path, "config=tiny_2uav", "scenario.start=[[1,1],[2")
    assert "error: cannot parse the value of override 'scenario.start=[[1,1],[2'" in err


def test_train_py_names_the_line_of_a_duplicate_key_in_a_users_file(tmp_path, run_script):
    dup = tmp_path / "own" / "dup.yaml"
    dup.parent.mkdir()
    dup.write_text("seed: 1\nseed: 2\n")
    err = _refused(run_script, tmp_path, f"config={dup}")
    assert (
        f"error: config {dup} is not valid YAML: line 2, column 1: found duplicate key seed" in err
    )
