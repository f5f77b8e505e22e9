"""The ament_python package: colcon build in a temporary workspace, the installed share files,
and an executable started the way `ros2 run labcl_ros <exe>` resolves it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from labcl_ros.detector import DEFAULT_MODEL_NAME

REPO_ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

EXPECTED_EXEC_DEPENDS = {
    "rclpy", "sensor_msgs", "geometry_msgs", "visualization_msgs", "std_msgs", "diagnostic_msgs",
    "builtin_interfaces", "python3-numpy", "python3-opencv", "python3-yaml",
}
EXECUTABLES = ("labcl_node", "labcl_lifecycle_node", "labcl_train", "labcl_eval", "labcl_replay", "labcl_synth",
               "labcl_bench", "labcl_export")


def test_package_xml_is_format_3_ament_python() -> None:
    root = ET.parse(REPO_ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "labcl_ros"
    assert {e.text for e in root.findall("exec_depend")} == EXPECTED_EXEC_DEPENDS
    assert {e.text for e in root.findall("test_depend")} == {"python3-pytest"}
    assert root.findtext("export/build_type") == "ament_python"
    assert root.findtext("license") == "Apache-2.0"


def test_versions_agree() -> None:
    import labcl_ros

    version = ET.parse(REPO_ROOT / "package.xml").getroot().findtext("version")
    assert version == labcl_ros.__version__
    assert f'version="{version}"' in (REPO_ROOT / "setup.py").read_text()


def test_share_holds_package_xml_config_and_ament_marker(colcon_install: Path) -> None:
    share = colcon_install / "share" / "labcl_ros"
    assert (share / "package.xml").read_bytes() == (REPO_ROOT / "package.xml").read_bytes()
    assert (colcon_install / "share" / "ament_index" / "resource_index" / "packages" / "labcl_ros").is_file()
    sources = sorted(p.name for p in (REPO_ROOT / "config").glob("*") if p.suffix in (".yaml", ".xml"))
    installed = sorted(p.name for p in (share / "config").glob("*")) if (share / "config").is_dir() else []
    assert installed == sources
    launch = sorted(p.name for p in (REPO_ROOT / "launch").glob("*") if p.is_file())
    installed_launch = sorted(p.name for p in (share / "launch").glob("*")) if (share / "launch").is_dir() else []
    assert installed_launch == launch


def test_every_console_script_lands_in_lib_package(colcon_install: Path, ros2_run_command) -> None:
    for name in EXECUTABLES:
        command = ros2_run_command(colcon_install, name)
        assert Path(command[0]) == colcon_install / "lib" / "labcl_ros" / name


def test_unknown_executable_is_reported(colcon_install: Path, ros2_run_command) -> None:
    with pytest.raises(AssertionError, match="no executable 'labcl_nope'"):
        ros2_run_command(colcon_install, "labcl_nope")


def test_prefix_without_the_package_is_reported(tmp_path, ros2_run_command) -> None:
    with pytest.raises(AssertionError, match="not in the ament index"):
        ros2_run_command(tmp_path, "labcl_eval")


def test_installed_package_is_imported_not_the_source_tree(colcon_install: Path, installed_env, tmp_path) -> None:
    script = "import labcl_ros, labcl_ros.detector as d; print(labcl_ros.__file__); print(d.default_model_path())"
    result = subprocess.run([sys.executable, "-c", script], env=installed_env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    module_file, model_path = (Path(line) for line in result.stdout.split())
    site = colcon_install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert module_file.is_relative_to(site)
    # The shipped model (package data) is looked up inside the installed package.
    assert model_path.parent == site / "labcl_ros" / "models"
    shipped = sorted(p.name for p in (REPO_ROOT / "labcl_ros" / "models").glob("*.pt"))
    assert sorted(p.name for p in model_path.parent.glob("*.pt")) == shipped


def test_every_source_module_is_installed(colcon_install: Path) -> None:
    """A sub-package without __init__.py would silently be left out by find_packages."""
    site = colcon_install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    source = {p.relative_to(REPO_ROOT).as_posix() for p in (REPO_ROOT / "labcl_ros").rglob("*.py")}
    installed = {p.relative_to(site).as_posix() for p in (site / "labcl_ros").rglob("*.py")}
    assert source - installed == set()


def test_labcl_eval_starts_the_ros2_run_way(colcon_install: Path, installed_env, ros2_run_command,
                                            tmp_path) -> None:
    command = ros2_run_command(colcon_install, "labcl_eval", "--help")
    result = subprocess.run(command, env=installed_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "usage:" in result.stdout
    assert "--checkpoint" in result.stdout
    assert "Traceback" not in result.stderr


def test_pip_install_ships_the_model_as_package_data(tmp_path) -> None:
    """Build and install from a copy of the working tree (the shared tree stays free of build/ and
    egg-info), with a stand-in model file, and find it through `default_model_path`."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO_ROOT, capture_output=True,
                            text=True, check=True).stdout.split("\n")
    source = tmp_path / "src"
    for name in filter(None, listed):
        if (REPO_ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO_ROOT / name, source / name)
    (source / "labcl_ros" / "models" / DEFAULT_MODEL_NAME).write_bytes(b"stand-in")
    target = tmp_path / "site"
    result = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                             "--quiet", "--target", str(target), str(source)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    script = "from labcl_ros.detector import default_model_path; print(default_model_path())"
    env = {**os.environ, "PYTHONPATH": str(target)}
    result = subprocess.run([sys.executable, "-c", script], env=env, cwd=tmp_path, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    model_path = Path(result.stdout.strip())
    assert model_path.is_relative_to(target)
    assert model_path.read_bytes() == b"stand-in"
    assert not (target / "test").exists()  # tests are not installed as a package
