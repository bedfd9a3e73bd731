"""The channel-model contract: an abstract base, keys a model does not read refused, and the
float32 bound checked on each model's own gains."""

from __future__ import annotations

from typing import ClassVar, Literal

import pytest
import torch
from pydantic import ValidationError

from deepnoma import physics
from deepnoma.config import ConfigError, load_config
from deepnoma.config.loader import validate_complete_config
from deepnoma.scenario import LosChannel, register_channel_model, unregister_channel_model


class Flat(physics.FreeSpaceChannel):
    """A gain of its own on top of free space: it inherits path_loss_exponent, reads nothing."""

    model: Literal["flat_test"] = "flat_test"  # type: ignore[assignment]
    level: float = 1e-4

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.full(d2_cells.shape, self.level, dtype=torch.float64).to(dtype)


class Steeper(physics.FreeSpaceChannel):
    """Free space with an extra factor: its gain reads the inherited exponent, and says so."""

    model: Literal["steeper_test"] = "steeper_test"  # type: ignore[assignment]
    inherited_keys: ClassVar[tuple[str, ...]] = ("path_loss_exponent",)

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return (0.5 * physics.gain_of_distance(d2_cells, self, torch.float64)).to(dtype)


class Ring(physics.ChannelModel):
    """A model on the abstract base whose gain peaks away from distance 0 (at d2 = 5)."""

    model: Literal["ring_test"] = "ring_test"
    peak: float = 1e-6

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        base = torch.full(d2_cells.shape, 1e-6, dtype=torch.float64)
        return torch.where(d2_cells == 5, self.peak, base).to(dtype)


@pytest.fixture(autouse=True)
def _registered():
    for cls in (Flat, Steeper, Ring):
        register_channel_model(cls)
    yield
    for cls in (Flat, Steeper, Ring):
        unregister_channel_model(cls.model_fields["model"].default)


def test_the_base_is_abstract_and_free_space_a_model_of_its_own():
    with pytest.raises(TypeError, match="abstract"):
        physics.ChannelModel()  # type: ignore[abstract]
    assert "path_loss_exponent" not in physics.ChannelModel.model_fields
    assert physics.FreeSpaceChannel().model == "free_space"
    assert physics.ChannelParams is physics.FreeSpaceChannel  # the former name
    channel = load_config("paper_2uav").scenario.channel
    assert type(channel) is physics.FreeSpaceChannel and not channel.unused_keys


def test_an_inherited_key_the_gain_does_not_read_is_refused_naming_key_model_and_fix():
    assert Flat.unused_keys == {"path_loss_exponent"}
    with pytest.raises(ConfigError) as err:
        load_config("tiny_2uav", ["scenario.channel={model: flat_test, path_loss_exponent: 7.5}"])
    msg = str(err.value)
    assert err.value.exit_code == 2
    assert (
        "scenario.channel: path_loss_exponent=7.5 is not a key of channel model 'flat_test'" in msg
    )
    assert "inherited from FreeSpaceChannel, channel model 'free_space'" in msg
    assert "drop path_loss_exponent, or, if Flat.mean_gain does read it, list it in" in msg
    with pytest.raises(ValidationError, match="not a key of channel model 'flat_test'"):
        Flat(path_loss_exponent=2.0)  # the default value too: the key itself is not the model's


def test_a_model_without_the_unused_key_saves_and_reloads_without_it():
    cfg = load_config("tiny_2uav", ["scenario.channel={model: flat_test, level: 2e-4}"])
    dump = cfg.model_dump()
    assert "path_loss_exponent" not in dump["scenario"]["channel"]
    assert dump["scenario"]["channel"]["level"] == 2e-4
    again = validate_complete_config(dump, "run/config.yaml")  # complete without the key
    assert again.scenario.channel == cfg.scenario.channel
    del dump["scenario"]["channel"]["level"]
    with pytest.raises(ConfigError, match=r"missing keys scenario\.channel\.level"):
        validate_complete_config(dump, "run/config.yaml")


@pytest.mark.parametrize("cls", [Steeper, LosChannel])
def test_a_model_that_reads_an_inherited_key_lists_it_and_its_gains_follow_it(cls):
    assert not cls.unused_keys and cls.inherited_keys == ("path_loss_exponent",)
    d2 = torch.arange(6)
    low, high = cls(), cls(path_loss_exponent=7.5)
    assert not torch.equal(low.mean_gain(d2, torch.float64), high.mean_gain(d2, torch.float64))
    name = cls.model_fields["model"].default
    cfg = load_config("tiny_2uav", [f"scenario.channel={{model: {name}, path_loss_exponent: 3}}"])
    assert cfg.scenario.channel.path_loss_exponent == 3.0
    assert cfg.model_dump()["scenario"]["channel"]["path_loss_exponent"] == 3.0


def test_inherited_keys_must_name_keys_the_model_inherits():
    with pytest.raises(TypeError, match=r"names \['altitude'\], which Typo does not inherit"):

        class Typo(physics.FreeSpaceChannel):
            model: Literal["typo_test"] = "typo_test"  # type: ignore[assignment]
            inherited_keys: ClassVar[tuple[str, ...]] = ("altitude",)

            def mean_gain(self, d2_cells, dtype=torch.float32):
                return physics.gain_of_distance(d2_cells, self, dtype)


def test_a_subclass_that_keeps_its_parents_gain_keeps_its_parents_keys():
    class Renamed(Flat):
        model: Literal["renamed_test"] = "renamed_test"  # type: ignore[assignment]

    class Again(LosChannel):
        model: Literal["again_test"] = "again_test"  # type: ignore[assignment]

    assert Renamed.unused_keys == {"path_loss_exponent"} and not Again.unused_keys


def test_the_float32_bound_reads_the_model_own_gain_not_the_free_space_exponent():
    # Free space at this link budget and altitude is far above the bound (300 dB + 60 dB);
    # this model's own gain is what counts: 1e-30, so 300 - 300 = 0 dB is fine.
    loud = {"tx_power_dbm": 100.0, "noise_dbm": -200.0, "altitude_m": 1e-3}
    with pytest.raises(ValidationError, match="altitude_m\\^-path_loss_exponent"):
        physics.FreeSpaceChannel(**loud)
    assert Flat(level=1e-30, **loud).mean_gain(torch.tensor([0])).item() == pytest.approx(1e-30)
    # And a model's own high gain is refused where free space's (the paper's) passes.
    with pytest.raises(ValidationError) as err:
        Flat(level=1e22)
    msg = str(err.value)
    assert "P/sigma^2 * the peak mean gain of channel model 'flat_test' = 323.0 dB" in msg
    assert "(tx_power_dbm=23, noise_dbm=-80, level=1e+22) is above 322.1 dB" in msg


def test_a_gain_that_peaks_away_from_zero_is_checked_on_the_grids_distances():
    # Fine directly below a UAV (1e-6), too high two cells across: the scenario refuses it.
    assert Ring(peak=1e25).mean_gain(torch.tensor([0])).item() == pytest.approx(1e-6)
    ok = load_config("tiny_2uav", ["scenario.channel={model: ring_test, peak: 1e-4}"])
    assert ok.scenario.channel.peak == 1e-4
    with pytest.raises(ConfigError) as err:
        load_config("tiny_2uav", ["scenario.channel={model: ring_test, peak: 1e25}"])
    msg = str(err.value)
    assert "scenario: channel: P/sigma^2 * the peak mean gain of channel model 'ring_test'" in msg
    assert "on the 5x5 grid is above 322.1 dB" in msg
    # A grid whose distances never reach d2 = 5 (one row of 2 cells) accepts it.
    one_row = load_config(
        "tiny_1uav",
        [
            "scenario.grid={nx: 2, ny: 1}",
            "scenario.users.clusters=[{x: [1, 1], y: [1, 1], p: 0.5}]",
            "scenario.test_start=[[2, 1]]",
            "scenario.channel={model: ring_test, peak: 1e25}",
        ],
    )
    assert one_row.scenario.channel.peak == 1e25


def test_a_non_finite_or_negative_gain_is_refused():
    with pytest.raises(ValidationError, match=r"gives the mean gain -1\.0: a mean gain must be"):
        Flat(level=-1.0)
