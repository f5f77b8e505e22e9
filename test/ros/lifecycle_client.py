"""What a lifecycle manager calls on a managed node, and nothing else: the `lifecycle_msgs`
services change_state, get_state and get_available_transitions, from a node that some executor
spins in another thread (the calls wait for the answers)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.node import Node

_spec = importlib.util.spec_from_file_location("labcl_test_waiting", Path(__file__).with_name("waiting.py"))
waiting = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(waiting)
DEADLINE_S, wait_for = waiting.DEADLINE_S, waiting.wait_for

TRANSITIONS = {
    "configure": Transition.TRANSITION_CONFIGURE,
    "cleanup": Transition.TRANSITION_CLEANUP,
    "activate": Transition.TRANSITION_ACTIVATE,
    "deactivate": Transition.TRANSITION_DEACTIVATE,
    "shutdown_from_unconfigured": Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
    "shutdown_from_inactive": Transition.TRANSITION_INACTIVE_SHUTDOWN,
    "shutdown_from_active": Transition.TRANSITION_ACTIVE_SHUTDOWN,
}


class LifecycleClient:
    def __init__(self, node: Node, target: str = "/labcl_node", start_timeout: float = DEADLINE_S) -> None:
        """Waits up to `start_timeout` for the services (a process may still be starting)."""
        self._change = node.create_client(ChangeState, f"{target}/change_state")
        self._state = node.create_client(GetState, f"{target}/get_state")
        self._transitions = node.create_client(GetAvailableTransitions, f"{target}/get_available_transitions")
        for client in (self._change, self._state, self._transitions):
            assert client.wait_for_service(timeout_sec=start_timeout), f"no service {client.srv_name}"

    @staticmethod
    def _call(client, request):
        future = client.call_async(request)
        wait_for(future.done, f"an answer from {client.srv_name}")
        return future.result()

    def change(self, transition: str) -> bool:
        """Trigger `transition` (a name of TRANSITIONS); True when it succeeded."""
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        return self._call(self._change, request).success

    def state(self) -> str:
        return self._call(self._state, GetState.Request()).current_state.label

    def available_transitions(self) -> list[str]:
        response = self._call(self._transitions, GetAvailableTransitions.Request())
        return sorted(t.transition.label for t in response.available_transitions)

    def walk(self, *transitions: str) -> None:
        for transition in transitions:
            assert self.change(transition), f"{transition} failed (state {self.state()})"
