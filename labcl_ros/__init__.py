"""LaB-CL parking-slot detection for ROS 2: a pure core (model, decoding, slot rules, data,
metrics) with thin ROS, bag and command-line adapters on top."""

__version__ = "0.1.0"
