"""The large shared-memory Fast DDS profile the harnesses hand to their processes."""

from __future__ import annotations

from pathlib import Path

import pytest

from labcl_ros.ros.fastdds import NO_PROFILE, large_shm_profile, profile_environment

REPO_PROFILE = Path(__file__).resolve().parents[2] / "config" / "fastdds_large_shm.xml"


def test_the_source_tree_profile_is_found_and_named_in_both_fast_dds_variables() -> None:
    assert large_shm_profile() == REPO_PROFILE
    env = profile_environment(REPO_PROFILE)
    assert env == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(REPO_PROFILE),
                   "FASTDDS_DEFAULT_PROFILES_FILE": str(REPO_PROFILE), "RMW_FASTRTPS_USE_QOS_FROM_XML": "0"}


def test_none_keeps_the_defaults_and_a_missing_file_is_an_error(tmp_path: Path) -> None:
    assert profile_environment(None) == {} and profile_environment(Path(NO_PROFILE)) == {}
    with pytest.raises(FileNotFoundError, match="missing.xml: Fast DDS profile not found"):
        profile_environment(tmp_path / "missing.xml")
