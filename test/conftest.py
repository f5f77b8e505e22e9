"""Shared fixtures: a tiny checkpoint, the colcon-installed package, `ros2 run` resolution,
the real PS2.0 samples, a forward pass the test holds (forward_gate.py), an isolated DDS domain
for the tests that talk over rclpy, and rclpy nodes and child processes cleaned up after a test.

The environment is set up at import time, before any test module imports torch or rclpy.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

# One DDS domain per test session, so concurrent sessions (and any robot on the network) never
# see each other's topics; LABCL_TEST_ROS_DOMAIN_ID pins it when a runner hands out domains.
os.environ["ROS_DOMAIN_ID"] = os.environ.get("LABCL_TEST_ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
# Keep discovery on the loopback interface (Jazzy's replacement for ROS_LOCALHOST_ONLY).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OMP_NUM_THREADS", "1")
# The ONNX exports the tests' detectors and nodes cache go to a folder of this session, never to
# the user's ~/.cache (removed at the end, see _session_cache_dir).
os.environ["LABCL_CACHE_DIR"] = tempfile.mkdtemp(prefix="labcl_test_cache_")

import pytest  # noqa: E402
import torch  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from labcl_ros.model.checkpoint import save_checkpoint  # noqa: E402
from labcl_ros.model.network import LaBCLNet, ModelConfig  # noqa: E402

torch.set_num_threads(1)
# Hypothesis's own timing checks (a deadline per example, slow data generation) measure the
# machine, not the code: off for every property test.
settings.register_profile("any_speed", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("any_speed")

REPO_ROOT = Path(__file__).resolve().parents[1]
# Never copied into the repository; tests that read them skip when the folder is absent.
REAL_SAMPLES = REPO_ROOT.parent / "shared" / "real_samples"
PACKAGE = "labcl_ros"

_gate_spec = importlib.util.spec_from_file_location("labcl_forward_gate", Path(__file__).with_name("forward_gate.py"))
_gate_module = importlib.util.module_from_spec(_gate_spec)
_gate_spec.loader.exec_module(_gate_module)
ForwardGate = _gate_module.ForwardGate


@pytest.fixture
def child_process() -> Iterator[Callable[..., subprocess.Popen]]:
    """`subprocess.Popen`, with every process it started that still runs killed after the test."""
    started: list[subprocess.Popen] = []

    def start(*args, **kwargs) -> subprocess.Popen:
        started.append(subprocess.Popen(*args, **kwargs))
        return started[-1]

    yield start
    for process in started:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.fixture
def ros_node() -> Iterator[Callable[[str], tuple]]:
    """Makes an rclpy node in a context of its own: (node, context), destroyed and shut down after
    the test. rclpy is imported here, so tests that never ask for a node never load it."""
    import rclpy
    from rclpy.context import Context

    made = []

    def make(name: str) -> tuple:
        context = Context()
        rclpy.init(context=context)
        made.append((rclpy.create_node(name, context=context), context))
        return made[-1]

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.shutdown(context=context)


def tiny_model_config_value() -> ModelConfig:
    """The smallest useful LaB-CL network: light backbone, 128 px input, 8 x 8 grid."""
    return ModelConfig(backbone="light", input_size=128, output_stride=16, feature_channels=32,
                       projector_hidden=64, projector_out=32, prototype_hidden=64)


@pytest.fixture
def tiny_model_config() -> ModelConfig:
    return tiny_model_config_value()


@pytest.fixture(scope="session", autouse=True)
def _session_cache_dir() -> Iterator[Path]:
    folder = Path(os.environ["LABCL_CACHE_DIR"])
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A randomly initialised tiny LaBCLNet saved as a full (training-parts) checkpoint."""
    torch.manual_seed(0)
    model = LaBCLNet(tiny_model_config_value()).eval()
    path = tmp_path_factory.mktemp("checkpoint") / "tiny.pt"
    return save_checkpoint(path, model, metadata={"note": "random weights for tests"})


@pytest.fixture
def forward_gate(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], ForwardGate]:
    """`forward_gate(name)`: a new `ForwardGate`, in a folder of its own (not the test's tmp_path),
    for a program whose forward passes the test holds and lets go."""
    return lambda name: ForwardGate(tmp_path_factory.mktemp(f"gate_{name}"))


@pytest.fixture
def real_samples() -> Path:
    if not REAL_SAMPLES.is_dir() or not any(REAL_SAMPLES.glob("*.json")):
        pytest.skip(f"real PS2.0 samples not found at {REAL_SAMPLES}")
    return REAL_SAMPLES


def _python_site(prefix: Path) -> Path:
    return prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"


def installed_environment(prefix: Path, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment `source <prefix>/setup.bash` gives a merged colcon install."""
    env = dict(os.environ if base is None else base)

    def prepend(name: str, value: Path) -> None:
        env[name] = os.pathsep.join([str(value)] + ([env[name]] if env.get(name) else []))

    prepend("AMENT_PREFIX_PATH", prefix)
    prepend("PYTHONPATH", _python_site(prefix))
    prepend("PATH", prefix / "bin")
    return env


@contextmanager
def _ament_prefix_path(prefix: Path) -> Iterator[None]:
    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix)] + ([saved] if saved else []))
    try:
        yield
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved


def resolve_ros2_run(prefix: Path, executable: str, *args: str) -> list[str]:
    """The command `ros2 run labcl_ros <executable> <args>` runs after sourcing `prefix`:
    the package prefix from the ament index, then `<package prefix>/lib/labcl_ros/<executable>`."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    with _ament_prefix_path(Path(prefix)):
        try:
            package_prefix = Path(get_package_prefix(PACKAGE))
        except PackageNotFoundError as exc:
            raise AssertionError(f"package '{PACKAGE}' is not in the ament index under {prefix}") from exc
    path = package_prefix / "lib" / PACKAGE / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise AssertionError(f"no executable '{executable}' found in {path.parent}")
    return [str(path), *args]


@pytest.fixture(scope="session")
def ros2_run_command() -> Callable[..., list[str]]:
    """`ros2_run_command(prefix, executable, *args) -> list[str]`, see `resolve_ros2_run`."""
    return resolve_ros2_run


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`colcon build` of this repository (copies, no symlinks) in a temporary workspace, once
    per session; returns the merged install prefix."""
    workspace = tmp_path_factory.mktemp("colcon_ws")
    colcon = Path(sys.executable).parent / "colcon"
    command = [
        str(colcon), "--log-base", str(workspace / "log"), "build",
        "--base-paths", str(REPO_ROOT), "--packages-select", PACKAGE, "--merge-install",
        "--build-base", str(workspace / "build"), "--install-base", str(workspace / "install"),
        "--event-handlers", "console_direct-",
    ]
    result = subprocess.run(command, cwd=workspace, capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise AssertionError(f"colcon build failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return workspace / "install"


@pytest.fixture(scope="session")
def installed_env(colcon_install: Path) -> dict[str, str]:
    """Environment for running the colcon-installed package (as after sourcing its setup)."""
    return installed_environment(colcon_install)
