"""An executor spinning in a background thread, stopped in the order rclpy needs.

`threading.Thread(target=executor.spin)` followed by `executor.shutdown()` and `destroy_node()`
races: the spin thread can still be inside a callback (the node's diagnostics timer, say) or about
to trigger the executor's guard condition when those handles are destroyed, and it dies with
`InvalidHandle` (seen on a slow, busy machine). Here the thread leaves its loop first and is
joined; only then is the executor shut down, and only after `stop()` may nodes be destroyed.
"""

from __future__ import annotations

import threading

from rclpy.executors import Executor, ExternalShutdownException

# How often the loop looks at its stop flag while idle; work wakes spin_once at once.
POLL_S = 0.05


class BackgroundSpin:
    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="labcl-spin", daemon=True)

    def start(self) -> BackgroundSpin:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set() and self.executor.context.ok():
                self.executor.spin_once(timeout_sec=POLL_S)
        except ExternalShutdownException:  # the context was shut down (Ctrl-C): nothing to stop
            pass

    def stop(self) -> None:
        """Finish the callback in progress, leave the loop, then shut the executor down."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.executor.shutdown()

    def __enter__(self) -> BackgroundSpin:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
