"""A model whose forward pass the test holds and releases, so a test knows exactly which frame is
inside the model while others arrive, at any machine speed.

  python forward_gate.py GATE_DIR PROGRAM [ARGS...]   (PROGRAM: a script, or -m MODULE)

runs PROGRAM (the colcon-installed labcl_node, labcl_ros.tools.replay, ...) with
`Detector.forward` gated: forward pass k (from 0) writes k + 1 to GATE_DIR/entered, then runs
only while GATE_DIR/allowed is absent or holds a number above k. A pass that began inside a
running ROS context also runs once that context shuts down (Ctrl-C), as a real one would finish.
Everything else is the real program. The test side is `ForwardGate`.
"""

from __future__ import annotations

import itertools
import os
import runpy
import sys
import time
from pathlib import Path

POLL_S = 0.005


def _write(path: Path, value: int) -> None:
    """Replace `path` at once, so a reader never sees it half written."""
    partial = path.with_name(f".{path.name}.{os.getpid()}")
    partial.write_text(str(value))
    os.replace(partial, path)


def _read(path: Path) -> int | None:
    try:
        return int(path.read_text())
    except FileNotFoundError:
        return None


class ForwardGate:
    """The test's side: how many forward passes began, and how many may run."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)

    def command(self, program: list[str]) -> list[str]:
        """`program` (a script and its arguments, or ['-m', module, ...]) run behind this gate."""
        return [sys.executable, str(Path(__file__).resolve()), str(self.folder), *program]

    def entered(self) -> int:
        return _read(self.folder / "entered") or 0

    def allow(self, count: int) -> None:
        """Let forward passes 0 .. count - 1 run; a later one waits."""
        _write(self.folder / "allowed", count)

    def hold(self) -> None:
        """The passes that began may finish; the next one waits inside the model."""
        self.allow(self.entered())

    def release(self) -> None:
        (self.folder / "allowed").unlink(missing_ok=True)

    def wait_entered(self, count: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while self.entered() < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(POLL_S)
        return True


def _may_run(folder: Path, k: int) -> bool:
    allowed = _read(folder / "allowed")
    return allowed is None or allowed > k


def _ros_running() -> bool:
    rclpy = sys.modules.get("rclpy")
    return rclpy is not None and rclpy.ok()


def install(folder: Path) -> None:
    from labcl_ros.detector import Detector

    forward = Detector.forward
    passes = itertools.count()

    def gated_forward(self, batch):
        k = next(passes)
        _write(folder / "entered", k + 1)
        in_ros = _ros_running()
        while not _may_run(folder, k) and not (in_ros and not _ros_running()):
            time.sleep(POLL_S)
        return forward(self, batch)

    Detector.forward = gated_forward


def main() -> None:
    folder, program, *args = sys.argv[1:]
    if program == "-m":
        module, *args = args
        sys.argv = [module, *args]
        sys.path[0] = os.getcwd()  # what `python -m` puts first
        install(Path(folder))
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    else:
        sys.argv = [program, *args]
        sys.path[0] = str(Path(program).resolve().parent)  # what running the script puts first
        install(Path(folder))
        runpy.run_path(program, run_name="__main__")


if __name__ == "__main__":
    main()
