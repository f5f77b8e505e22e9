"""The real `labcl_node` in its own process, as the stress runs, the demo and `labcl_bench --node`
start it: a command (by default this Python's `labcl_node`) with ROS arguments built from a params
file, a namespace, remaps and parameters; its stdout and stderr in a log file; its resident memory
sampled from /proc on request; stopped by a signal, and killed only if it does not exit in time."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

NODE_NAME = "labcl_node"


class NodeExitedError(RuntimeError):
    """The node process ended while it should be running; the message has its exit code and log tail."""


def default_node_command() -> list[str]:
    """The node's `main()` in a fresh interpreter, what the `labcl_node` executable runs."""
    return [sys.executable, "-m", "labcl_ros.tools.node"]


def read_rss_kb(pid: int) -> int | None:
    """Resident memory of a process in kB, None once it has gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


@dataclass
class NodeProcess:
    """The node as `command` plus `--ros-args`: the params file, then the namespace (the node keeps
    its name), remaps and parameters, so that a `-p` overrides the file. Logs to `log_path` (a new
    temporary file if None); `env` None inherits this process's environment."""

    command: list[str] = field(default_factory=default_node_command)
    namespace: str | None = None
    parameters: dict[str, object] = field(default_factory=dict)
    log_path: Path | None = None
    env: dict[str, str] | None = None
    params_file: Path | None = None
    remaps: dict[str, str] = field(default_factory=dict)
    # A session of its own: a Ctrl-C at the terminal reaches only the harness, which then stops the
    # node. False: the node is in the harness's process group and gets the terminal's signals too.
    own_session: bool = True
    sample_rss: bool = False  # every quarter second into `rss_samples`
    process: subprocess.Popen | None = None
    rss_samples: list[tuple[float, int]] = field(default_factory=list)  # (perf_counter, kB)
    _stop_sampling: threading.Event = field(default_factory=threading.Event)

    def ros_arguments(self) -> list[str]:
        args = ["--ros-args"]
        if self.params_file is not None:
            args += ["--params-file", str(self.params_file)]
        if self.namespace is not None:
            args += ["-r", f"__ns:={self.namespace}", "-r", f"__node:={NODE_NAME}"]
        for name, target in self.remaps.items():
            args += ["-r", f"{name}:={target}"]
        for name, value in self.parameters.items():
            text = json.dumps(value) if isinstance(value, bool) else str(value)
            args += ["-p", f"{name}:={text}"]
        return args

    def start(self) -> NodeProcess:
        if self.log_path is None:
            self.log_path = Path(tempfile.mkstemp(prefix="labcl_node_", suffix=".log")[1])
        with self.log_path.open("wb") as log:  # the child keeps its own copy of the descriptor
            self.process = subprocess.Popen(self.command + self.ros_arguments(), stdout=log, stderr=subprocess.STDOUT,
                                            env=self.env, start_new_session=self.own_session)
        if self.sample_rss:
            threading.Thread(target=self._sample_rss, daemon=True).start()
        return self

    def _sample_rss(self) -> None:
        while not self._stop_sampling.wait(0.25):
            rss = read_rss_kb(self.pid)
            if rss is not None:
                self.rss_samples.append((time.perf_counter(), rss))

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        """The exit code once it has exited (negative: the signal that ended it), else None."""
        return None if self.process is None else self.process.poll()

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def check_alive(self) -> None:
        """Raise NodeExitedError, with the last lines of the log, if the node has exited."""
        code = self.returncode
        if code is not None:
            tail = self.log().strip().splitlines()[-5:]
            raise NodeExitedError(f"{NODE_NAME} exited with code {code}: " + " | ".join(tail))

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> tuple[int | None, float]:
        """Send `sig` and wait; (exit code, seconds to exit), the code None if it had to be killed."""
        self._stop_sampling.set()
        if self.process is None:
            return None, 0.0
        if self.process.poll() is not None:
            return self.process.returncode, 0.0
        start = time.perf_counter()
        self.process.send_signal(sig)
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return None, time.perf_counter() - start
        return code, time.perf_counter() - start
