"""Bags without a ROS graph, through `rosbags`: reading image bags (ROS 1, ROS 2 sqlite3 and mcap),
writing bags atomically, offline replay through the `Detector`, and folders of images into bags.

Bags made from an image folder carry a `/labels` topic (std_msgs/String, JSON) next to the images:
one message per image, at the image's log time, `{"stamp": [sec, nanosec], "stem": "<file stem>",
"label": <DMPR label or null>}`. The stamp pairs it with the image (and with the node's outputs,
which keep the input stamp), the stem names prediction files so a label folder matches them.
"""

from labcl_ros.bag.reader import BagError, BagTruncatedError, Frame, ImageBag, frame_name
from labcl_ros.bag.writer import BagWriter

__all__ = ["BagError", "BagTruncatedError", "BagWriter", "Frame", "ImageBag", "frame_name"]
