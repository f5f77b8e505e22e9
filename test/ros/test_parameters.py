"""labcl_ros.ros.parameters: the parameter table, its ranges against DetectorConfig.validate, and
params files (config/labcl.yaml is every parameter at its default)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from labcl_ros.config import ConfigError, DetectorConfig
from labcl_ros.ros.parameters import (
    PARAMETERS,
    PARAMETERS_BY_NAME,
    NodeSettings,
    load_params_file,
    settings_from_values,
)

PARAMS_FILE = Path(__file__).resolve().parents[2] / "config" / "labcl.yaml"
# GeometryConfig.validate leaves the origin pixel free; the parameter range bounds it for the node
# and for params files.
UNBOUNDED_BY_VALIDATE = {"geometry.origin_u", "geometry.origin_v"}
DETECTOR_NAMES = [f"{section.name}.{item.name}" for section in dataclasses.fields(DetectorConfig)
                  for item in dataclasses.fields(getattr(DetectorConfig(), section.name))]


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


def test_shipped_params_file_holds_every_parameter_at_its_default() -> None:
    values = _flat(yaml.safe_load(PARAMS_FILE.read_text())["labcl_node"]["ros__parameters"])
    assert sorted(values) == sorted(PARAMETERS_BY_NAME)
    assert all(values[spec.name] == spec.default for spec in PARAMETERS)
    assert load_params_file(PARAMS_FILE) == NodeSettings()


def test_every_detector_field_is_a_described_parameter_with_a_range() -> None:
    for name in DETECTOR_NAMES:
        spec = PARAMETERS_BY_NAME[name]
        descriptor = spec.descriptor()
        assert descriptor.description and not descriptor.read_only
        (value_range,) = descriptor.floating_point_range
        assert (value_range.from_value, value_range.to_value) == spec.range


@pytest.mark.parametrize("name", DETECTOR_NAMES)
def test_ranges_are_the_ones_validate_enforces(name: str) -> None:
    lo, hi = PARAMETERS_BY_NAME[name].range
    section, key = name.split(".")
    for outside in (lo - 1e-3, hi + 1e-3, float("nan")):
        if name not in UNBOUNDED_BY_VALIDATE:
            config = DetectorConfig()
            setattr(getattr(config, section), key, outside)
            with pytest.raises(ConfigError, match=key):
                config.validate()
        with pytest.raises(ConfigError, match="outside"):
            settings_from_values({name: outside})
    if not key.endswith("_sq"):  # min/max pairs also need min <= max, tested below
        for inside in (lo, hi):
            assert getattr(getattr(settings_from_values({name: inside}).detector, section), key) == inside


def test_read_only_parameters_say_so() -> None:
    for name in ("model_path", "device", "require_device", "backend", "compressed", "qos_reliability"):
        descriptor = PARAMETERS_BY_NAME[name].descriptor()
        assert descriptor.read_only and "read only" in descriptor.description.lower()
    for name in ("frame_id", "publish_debug_image"):
        assert not PARAMETERS_BY_NAME[name].descriptor().read_only


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"slots.parallel_min_sq": 0.5}, "parallel_min_sq .* is larger than parallel_max_sq"),
        ({"decode.score_threshold": "high"}, "'decode.score_threshold' must be float"),
        ({"publish_debug_image": 1}, "'publish_debug_image' must be bool"),
        ({"qos_reliability": "sometimes"}, "'qos_reliability' must be one of"),
        ({"backend": "tensorrt"}, "'backend' must be one of auto, torch, onnx"),
        ({"decode.threshold": 0.3}, "unknown parameter 'decode.threshold'"),
    ],
)
def test_invalid_values_name_the_parameter(values: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        settings_from_values(values)


def test_params_file_variants(tmp_path: Path) -> None:
    wildcard = tmp_path / "wildcard.yaml"
    wildcard.write_text("/**:\n  ros__parameters:\n    frame_id: odom\n    geometry:\n      metres_per_pixel: 1\n")
    settings = load_params_file(wildcard)
    assert settings.frame_id == "odom" and settings.detector.geometry.metres_per_pixel == 1.0  # 1 read as 1.0
    other = tmp_path / "other.yaml"
    other.write_text("some_other_node:\n  ros__parameters:\n    x: 1\n")
    with pytest.raises(ConfigError, match="no 'labcl_node:'"):
        load_params_file(other)
    typo = tmp_path / "typo.yaml"
    typo.write_text("labcl_node:\n  ros__parameters:\n    slots:\n      depth_parralel_m: 2.0\n")
    with pytest.raises(ConfigError, match=f"{typo}: unknown parameter 'slots.depth_parralel_m'"):
        load_params_file(typo)
