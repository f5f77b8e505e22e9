"""`LabclLifecycleNode`: `labcl_node` as a managed (lifecycle) node, for a lifecycle manager that
switches perception on for parking and off on the road, and swaps models without a restart.

Its transitions run `SlotDetectionMixin`'s steps, the code `LabclNode` runs at start:

  unconfigured  parameters declared, no model, no image subscription, no outputs (the start)
  configure     check the parameters and load the model; a failure is logged and the node stays
                unconfigured, to be configured again once the parameter is fixed
  inactive      model loaded, outputs exist but publish nothing, no image subscription
  activate      subscribe and publish (lifecycle publishers)
  deactivate    unsubscribe and stop the worker: no image is received, decoded or run
  cleanup       destroy the outputs and release the model; model_path, device, backend and the
                other parameters read only in labcl_node may change now
  shutdown      from any of the three, releasing what is held; finalized until the process ends

/diagnostics reports the state in every state.
"""

from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile

from labcl_ros.ros.node import SlotDetectionMixin


class LabclLifecycleNode(SlotDetectionMixin, LifecycleNode):
    SETTABLE_WHILE_UNCONFIGURED = True

    @property
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def _create_output_publisher(self, message_type: type, topic: str, qos: QoSProfile) -> Publisher:
        return self.create_lifecycle_publisher(message_type, topic, qos)

    def _destroy_output_publisher(self, publisher: Publisher) -> None:
        self.destroy_lifecycle_publisher(publisher)

    # rclpy turns an exception in a transition into an ERROR without a word in the log: every
    # callback here logs why it failed and returns FAILURE, which keeps the node where it was.

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001 - a model that cannot be loaded must leave the node alive
            self.get_logger().error(f"configure failed, still unconfigured: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        super().on_activate(state)  # the outputs publish from the first frame on
        try:
            self._activate()
        except Exception as exc:  # noqa: BLE001 - reported, and the node stays inactive
            self._deactivate()
            super().on_deactivate(state)
            self.get_logger().error(f"activate failed, still inactive: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self.get_logger().info(f"inactive: unsubscribed from {self._topic}")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self.get_logger().info("model released")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info(f"shut down from {state.label}: finalized")
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()  # back to unconfigured with nothing held
        return super().on_error(state)
