"""labcl_ros.harness.node_process: the ROS arguments it builds, and start, log, check and stop on a
stand-in Python process (the real node under it is test/hardening, test/tools/test_demo.py and
test/tools/test_bench_node.py)."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from labcl_ros.harness.node_process import NodeExitedError, NodeProcess

DEADLINE_S = 60.0  # only for failing instead of hanging on a busy machine


def _python(code: str) -> list[str]:
    return [sys.executable, "-c", code]  # the ROS arguments land in its sys.argv, unread


def test_ros_arguments_put_the_params_file_first_so_that_parameters_override_it() -> None:
    node = NodeProcess(namespace="/car", parameters={"model_path": Path("/m.pt"), "publish_debug_image": True,
                                                     "decode.score_threshold": 0.5},
                       params_file=Path("/p.yaml"), remaps={"image": "/camera/image", "/diagnostics": "/car/diag"})
    assert node.ros_arguments() == [
        "--ros-args", "--params-file", "/p.yaml", "-r", "__ns:=/car", "-r", "__node:=labcl_node",
        "-r", "image:=/camera/image", "-r", "/diagnostics:=/car/diag",
        "-p", "model_path:=/m.pt", "-p", "publish_debug_image:=true", "-p", "decode.score_threshold:=0.5"]
    assert NodeProcess().ros_arguments() == ["--ros-args"]
    assert NodeProcess().command[1:] == ["-m", "labcl_ros.tools.node"]


def test_an_exited_process_is_one_error_with_its_exit_code_and_log_tail(tmp_path: Path) -> None:
    code = "import sys\nfor k in range(8): print(f'line {k}')\nprint('last words', file=sys.stderr)\nsys.exit(3)"
    node = NodeProcess(_python(code), log_path=tmp_path / "node.log").start()
    node.process.wait(DEADLINE_S)
    assert not node.alive() and node.returncode == 3
    with pytest.raises(NodeExitedError) as error:
        node.check_alive()
    assert str(error.value) == "labcl_node exited with code 3: line 4 | line 5 | line 6 | line 7 | last words"
    assert node.stop() == (3, 0.0)


def test_stop_signals_and_kills_only_a_process_that_does_not_exit(tmp_path: Path) -> None:
    ignores_sigint = ("import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('ready', flush=True)\n"
                      "time.sleep(600)")
    node = NodeProcess(_python(ignores_sigint), log_path=tmp_path / "stubborn.log", sample_rss=True).start()
    deadline = time.monotonic() + DEADLINE_S
    while "ready" not in node.log() or not node.rss_samples:
        assert time.monotonic() < deadline and node.alive(), node.log()
        time.sleep(0.05)
    assert node.rss_samples[-1][1] > 0
    code, seconds = node.stop(signal.SIGINT, timeout=0.5)
    assert code is None and seconds >= 0.5 and node.returncode == -signal.SIGKILL

    node = NodeProcess(_python("import time; time.sleep(600)"), log_path=tmp_path / "sleeper.log").start()
    code, _ = node.stop(signal.SIGTERM, timeout=DEADLINE_S)
    assert code == -signal.SIGTERM and not node.alive()
