"""Configuration files: malformed YAML, unknown keys and wrong types each give one ConfigError that
names the file and the key, before anything runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from labcl_ros.config import ConfigError, DetectorConfig, load_config


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "detector.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text", [
    "decode: {score_threshold: 0.5\n",  # unclosed flow mapping
    "decode:\n  score_threshold: 0.5\n bad_indent: 1\n",
    "decode:\n\t- tab\n",
    "key: [1, 2\n",
    "? [a\n",
    "decode: &a\n  x: *b\n",  # undefined alias
])
def test_malformed_yaml_names_the_file(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match="malformed YAML") as info:
        load_config(DetectorConfig, path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("text, key", [
    ("decoder:\n  score_threshold: 0.5\n", "decoder"),
    ("decode:\n  scor_threshold: 0.5\n", "decode.scor_threshold"),
    ("slots:\n  depth_perpendicular: 5.0\n", "slots.depth_perpendicular"),
    ("geometry:\n  metres_per_pixel: 0.01\n  origin_w: 3\n", "geometry.origin_w"),
])
def test_unknown_keys_name_the_key_and_file(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match="unknown key") as info:
        load_config(DetectorConfig, path)
    assert str(path) in str(info.value)
    assert f"'{key}'" in str(info.value)


@pytest.mark.parametrize("text, key", [
    ("decode:\n  score_threshold: high\n", "decode.score_threshold"),
    ("decode:\n  score_threshold: true\n", "decode.score_threshold"),  # a bool is not a number
    ("decode:\n  nms_distance: [0.1]\n", "decode.nms_distance"),
    ("slots:\n  third_point_dot: null\n", "slots.third_point_dot"),
    ("geometry: 0.01\n", "geometry"),
    ("decode: [score_threshold, 0.5]\n", "decode"),
])
def test_wrong_types_name_the_key_and_file(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(DetectorConfig, path)
    assert str(path) in str(info.value)
    assert f"'{key}" in str(info.value)


@pytest.mark.parametrize("text", ["- a\n- b\n", "just a string\n", "42\n"])
def test_a_top_level_that_is_not_a_mapping_is_refused(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match="top level") as info:
        load_config(DetectorConfig, path)
    assert str(path) in str(info.value)


def test_unreadable_and_missing_files_name_the_file(tmp_path: Path) -> None:
    for path in (tmp_path / "absent.yaml", tmp_path):
        with pytest.raises(ConfigError, match="cannot read") as info:
            load_config(DetectorConfig, path)
        assert str(path) in str(info.value)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x01garbage\x80")
    with pytest.raises(ConfigError, match="not UTF-8") as info:
        load_config(DetectorConfig, binary)
    assert str(binary) in str(info.value)


@pytest.mark.parametrize("text, key", [
    ("decode:\n  score_threshold: 1.5\n", "score_threshold"),
    ("decode:\n  score_threshold: .nan\n", "score_threshold"),
    ("slots:\n  perpendicular_min_sq: 0.2\n  perpendicular_max_sq: 0.1\n", "perpendicular_min_sq"),
    ("geometry:\n  metres_per_pixel: 0.0\n", "metres_per_pixel"),
])
def test_out_of_range_values_are_refused_by_name(tmp_path: Path, text: str, key: str) -> None:
    config = load_config(DetectorConfig, _write(tmp_path, text))
    with pytest.raises(ConfigError, match=key):
        config.validate()


def test_a_valid_file_loads(tmp_path: Path) -> None:
    config = load_config(DetectorConfig, _write(tmp_path, "decode:\n  score_threshold: 0.3\n"))
    config.validate()
    assert config.decode.score_threshold == 0.3


ALIAS_BOMB = "\n".join(["a0: &a0 [x, y]"] + [f"a{k}: &a{k} [*a{k - 1}, *a{k - 1}]" for k in range(1, 41)])


def _error_in_a_subprocess(script: str, path: Path) -> str:
    """Run `script` on `path` in a fresh process with a time limit; its printed ConfigError."""
    try:
        result = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True,
                                timeout=60, cwd=Path(__file__).resolve().parents[2])
    except subprocess.TimeoutExpired:
        pytest.fail(f"the error message for an alias bomb in {path.name} hung")
    assert result.returncode == 0, result.stderr
    assert str(path) in result.stdout and len(result.stdout) < 2000
    return result.stdout


def test_a_yaml_alias_bomb_gives_a_short_error(tmp_path: Path) -> None:
    """Aliases nest one list 2^40 times in a few lines; quoting the value must not expand it."""
    path = _write(tmp_path, ALIAS_BOMB + "\ndecode:\n  score_threshold: *a40\n")
    script = (
        "import sys\n"
        "from labcl_ros.config import ConfigError, DetectorConfig, from_dict, load_yaml\n"
        "data = load_yaml(sys.argv[1])\n"
        "try:\n"
        "    from_dict(DetectorConfig, {'decode': data['decode']}, sys.argv[1])\n"
        "except ConfigError as exc:\n"
        "    print(exc)\n"
    )
    assert "'decode.score_threshold' must be float" in _error_in_a_subprocess(script, path)


def test_a_params_file_alias_bomb_gives_a_short_error(tmp_path: Path) -> None:
    """The same through the node's params file as `labcl_replay --params` reads it."""
    path = _write(tmp_path, ALIAS_BOMB + "\nlabcl_node:\n  ros__parameters:\n    frame_id: *a40\n")
    script = (
        "import sys\n"
        "from labcl_ros.config import ConfigError\n"
        "from labcl_ros.ros.parameters import load_params_file\n"
        "try:\n"
        "    load_params_file(sys.argv[1])\n"
        "except ConfigError as exc:\n"
        "    print(exc)\n"
    )
    assert "'frame_id' must be str" in _error_in_a_subprocess(script, path)
