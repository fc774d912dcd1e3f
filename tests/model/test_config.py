import dataclasses

import pytest

from pmatch_sfm.model.config import (
    PRESETS,
    PMatchConfig,
    RefinerConfig,
    config_from_dict,
    config_to_dict,
    get_preset,
)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_config_round_trips_through_plain_data(name):
    config = get_preset(name)
    assert config_from_dict(config_to_dict(config)) == config


def test_unknown_key_is_an_error_naming_the_key():
    data = config_to_dict(get_preset("small"))
    data["encoder"]["widht"] = 3
    with pytest.raises(ValueError, match="widht"):
        config_from_dict(data)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(KeyError, match="official"):
        get_preset("tiny")


def test_invalid_configs_are_rejected():
    with pytest.raises(ValueError, match="strides"):
        PMatchConfig(refiners=(RefinerConfig(scale=8, displacement_dim=4),))
    with pytest.raises(ValueError, match="divisible"):
        dataclasses.replace(PMatchConfig(), transformer=dataclasses.replace(
            PMatchConfig().transformer, num_heads=7))
    with pytest.raises(ValueError, match="layer type"):
        dataclasses.replace(PMatchConfig(), transformer=dataclasses.replace(
            PMatchConfig().transformer, matching_layers=("self", "crosss")))
    with pytest.raises(ValueError, match="upsample_size"):
        PMatchConfig(upsample_size=100)


def test_official_refiner_widths_match_the_release():
    config = get_preset("official")
    widths = [config.refiner_input_dim(r) for r in config.refiners]
    assert widths == [1393, 449, 272, 12]
