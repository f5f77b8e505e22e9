"""The ROS 2 adapter: message conversion (`messages`), parameters and the `LabclNode`."""
