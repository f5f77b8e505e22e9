"""A camera stand-in for the node tests, run in its own process: publishes numbered frames and
waits for the node's answer on `junctions` before sending the next, so every frame can be
answered without timing assumptions. Imports no torch, so it starts quickly.

  python image_publisher.py --width 600 --height 600 --reliability best_effort --count 3
"""

from __future__ import annotations

import argparse
import array
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from labcl_ros.imaging import encode_compressed, encode_raw


def frame_image(index: int, width: int, height: int) -> np.ndarray:
    """The BGR frame number `index`: blocks of random colour, the same in every process."""
    rng = np.random.default_rng(1000 + index)
    blocks = rng.integers(0, 256, (12, 12, 3), dtype=np.uint8)
    import cv2

    return cv2.resize(blocks, (width, height), interpolation=cv2.INTER_NEAREST)


def frame_message(index: int, width: int, height: int, encoding: str, padding: int,
                  compressed: str | None) -> Image | CompressedImage:
    image = frame_image(index, width, height)
    payload = array.array("B")
    if compressed:
        payload.frombytes(encode_compressed(image, compressed))
        message = CompressedImage(format=compressed, data=payload)
    else:
        step, data = encode_raw(image, encoding, padding)
        payload.frombytes(data)
        message = Image(height=height, width=width, encoding=encoding, step=step, data=payload)
    message.header.stamp.sec = 100 + index
    message.header.stamp.nanosec = 12345
    message.header.frame_id = "camera"
    return message


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topic", default="image")
    parser.add_argument("--width", type=int, default=600)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--encoding", default="bgr8")
    parser.add_argument("--padding", type=int, default=0)
    parser.add_argument("--compressed", choices=("jpeg", "png"))
    parser.add_argument("--reliability", choices=("reliable", "best_effort"), default="reliable")
    parser.add_argument("--count", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args()

    reliability = ReliabilityPolicy.RELIABLE if args.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    message_type = CompressedImage if args.compressed else Image
    rclpy.init()
    node = rclpy.create_node("test_image_publisher")
    publisher = node.create_publisher(message_type, args.topic, QoSProfile(depth=5, reliability=reliability))
    answered: set[int] = set()
    node.create_subscription(PointCloud2, "junctions", lambda m: answered.add(m.header.stamp.sec - 100),
                             QoSProfile(depth=10))
    deadline = time.monotonic() + args.timeout

    def wait_for(condition) -> bool:
        while not condition():
            if time.monotonic() > deadline:
                return False
            rclpy.spin_once(node, timeout_sec=0.05)
        return True

    def node_subscribed() -> bool:
        # The node follows our reliability; wait until its subscription matches it and us.
        infos = node.get_subscriptions_info_by_topic(publisher.topic_name)
        return publisher.get_subscription_count() > 0 and any(
            i.qos_profile.reliability == reliability for i in infos
        ) and len(node.get_publishers_info_by_topic(node.resolve_topic_name("junctions"))) > 0

    if not wait_for(node_subscribed):
        print("no subscription with our reliability appeared", file=sys.stderr)
        return 1
    time.sleep(0.3)  # let discovery of the junctions publisher settle in both directions
    for index in range(args.count):
        publisher.publish(frame_message(index, args.width, args.height, args.encoding, args.padding,
                                        args.compressed))
        if not wait_for(lambda index=index: index in answered):
            print(f"frame {index} was not answered", file=sys.stderr)
            return 1
    print(f"answered {sorted(answered)}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
