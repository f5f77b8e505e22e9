"""Strict configuration loading: unknown keys and wrong types are errors naming key and file."""

from __future__ import annotations

import math

import pytest

from labcl_ros.config import (
    ConfigError,
    DecodeConfig,
    DetectorConfig,
    SlotConfig,
    from_dict,
    load_config,
    load_yaml,
)
from labcl_ros.model.network import ModelConfig
from labcl_ros.training.config import train_config_from_dict


def test_defaults_are_dmpr_ps_values() -> None:
    config = DetectorConfig()
    config.validate()
    assert config.decode.boundary == pytest.approx(40 / 600)  # not DMPR-PS's 0.05: PS2.0's label window
    assert config.decode.nms_distance == 0.0625
    assert config.slots.perpendicular_min_sq == pytest.approx(0.044771, abs=1e-6)
    assert config.slots.parallel_max_sq == pytest.approx(0.444495, abs=1e-6)
    assert config.slots.third_point_dot == 0.8
    assert config.slots.bridge_angle == pytest.approx(0.2360, abs=1e-4)
    assert config.slots.separator_angle == pytest.approx(0.4234, abs=1e-4)
    assert config.geometry.metres_per_pixel == pytest.approx(10 / 600)


def test_nested_mapping_and_int_as_float() -> None:
    config = from_dict(DetectorConfig, {"decode": {"score_threshold": 0.3, "nms_distance": 0},
                                        "slots": {"depth_parallel_m": 2}})
    assert config.decode.score_threshold == 0.3
    assert isinstance(config.decode.nms_distance, float) and config.decode.nms_distance == 0.0
    assert config.slots.depth_parallel_m == 2.0
    assert config.slots.depth_perpendicular_m == SlotConfig().depth_perpendicular_m


def test_unknown_key_names_key_and_source() -> None:
    with pytest.raises(ConfigError, match=r"params\.yaml: unknown key 'decode\.score_thresh'") as info:
        from_dict(DetectorConfig, {"decode": {"score_thresh": 0.3}}, "params.yaml")
    assert "score_threshold" in str(info.value)  # the known keys are listed
    with pytest.raises(ConfigError, match="unknown key 'decodes'"):
        from_dict(DetectorConfig, {"decodes": {}}, "params.yaml")


@pytest.mark.parametrize(("data", "where"), [
    ({"decode": {"score_threshold": "high"}}, "decode.score_threshold"),
    ({"decode": {"score_threshold": True}}, "decode.score_threshold"),  # a bool is not a number
    ({"decode": {"score_threshold": None}}, "decode.score_threshold"),
    ({"slots": [1, 2]}, "slots"),
])
def test_wrong_type_names_key_and_source(data: dict, where: str) -> None:
    with pytest.raises(ConfigError, match=rf"cfg\.yaml: '{where}' must be"):
        from_dict(DetectorConfig, data, "cfg.yaml")


def test_model_config_types() -> None:
    assert from_dict(ModelConfig, {"backbone": "light", "input_size": 256}).grid_size == 8
    with pytest.raises(ConfigError, match="'input_size' must be int"):
        from_dict(ModelConfig, {"input_size": 256.0}, "ckpt")
    with pytest.raises(ConfigError, match="'backbone' must be str"):
        from_dict(ModelConfig, {"backbone": 50}, "ckpt")


def test_mappings_coerce_keys_and_values_by_name() -> None:
    assert train_config_from_dict({"lr_factors": {"backbone.layer3.1.": 10}}).lr_factors == {"backbone.layer3.1.": 10.0}
    for data, message in (({"lr_factors": {"neck.": "fast"}}, "'lr_factors.neck.' must be float"),
                          ({"lr_factors": {3: 2.0}}, "'lr_factors key 3' must be str"),
                          ({"lr_factors": ["neck."]}, "'lr_factors' must be dict"),
                          ({"lr_factors": {"neck.": 0.0}}, r"lr_factors\['neck.'\] must be positive")):
        with pytest.raises(ConfigError, match=message):
            train_config_from_dict(data)


def test_top_level_must_be_a_mapping() -> None:
    with pytest.raises(ConfigError, match="must be a mapping"):
        from_dict(DecodeConfig, [0.5], "x.yaml")
    assert from_dict(DecodeConfig, None) == DecodeConfig()


@pytest.mark.parametrize(("config", "name"), [
    (DecodeConfig(score_threshold=1.5), "score_threshold"),
    (DecodeConfig(boundary=-0.1), "boundary"),
    (DecodeConfig(nms_distance=math.nan), "nms_distance"),
    (SlotConfig(perpendicular_min_sq=0.2, perpendicular_max_sq=0.1), "perpendicular_min_sq"),
    (SlotConfig(separator_angle=4.0), "separator_angle"),
    (SlotConfig(depth_slanted_m=-1.0), "depth_slanted_m"),
])
def test_validate_names_the_bad_value(config, name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        config.validate()


def test_load_yaml_file_and_section(tmp_path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("detector:\n  decode:\n    score_threshold: 0.25\n  geometry:\n    origin_v: 320\n")
    config = load_config(DetectorConfig, path, section="detector")
    assert config.decode.score_threshold == 0.25
    assert config.geometry.origin_v == 320.0
    assert load_config(DetectorConfig, path, section="absent") == DetectorConfig()
    path.write_text("")
    assert load_yaml(path) == {}


def test_yaml_errors_name_the_file(tmp_path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("decode: [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: malformed YAML"):
        load_yaml(broken)
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list\.yaml: the top level must be a mapping"):
        load_yaml(listing)
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read"):
        load_yaml(tmp_path / "missing.yaml")
    typo = tmp_path / "typo.yaml"
    typo.write_text("decode:\n  nms: 0.1\n")
    with pytest.raises(ConfigError, match=r"typo\.yaml: unknown key 'decode\.nms'"):
        load_config(DetectorConfig, typo)
