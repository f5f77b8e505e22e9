"""The node demo behind `make demo`: synthetic scenes -> a bag -> the real labcl_node over DDS ->
a bag of its outputs, each answer scored against its frame's label with the PS2.0 protocol.

`run_demo` does it all in one output folder (scenes/, input_bag/, output_bag/, frames/, node.log);
what it reports goes to its `say` and `on_frame` callbacks, which `labcl_ros.tools.demo` prints.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.bag.make_bag import make_bag
from labcl_ros.bag.reader import Frame, ImageBag
from labcl_ros.bag.writer import BagWriter
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import parse_label
from labcl_ros.data.synth import generate_dataset
from labcl_ros.detector import default_model_path
from labcl_ros.evaluation.matching import EvalConfig, MatchResult, match_junctions, match_slots, slot_ends
from labcl_ros.evaluation.metrics import OperatingPoint, operating_point
from labcl_ros.geometry import origin_pixel
from labcl_ros.harness.node_process import NodeProcess
from labcl_ros.imaging import decode_raw
from labcl_ros.ros.messages import cloud_points, raw_image
from labcl_ros.ros.parameters import load_params_file
from labcl_ros.ros.spinning import BackgroundSpin
from labcl_ros.structures import Junctions

DEMO_SEED = 2026  # not the training seed: the demo's scenes are new to the shipped model
MARKER = ".labcl_demo"  # marks a folder the demo made, so a rerun may replace it
JUNCTIONS_TOPIC, SLOTS_TOPIC, DEBUG_TOPIC = "junctions", "slots", "debug_image"
NODE_START_TIMEOUT_S = 180.0  # model load and DDS discovery on a busy machine
# After the last frame, at most how long to wait for its answer (the newest frame is always
# answered) and then for the debug images of the answered frames; both waits end when they come.
ANSWER_TIMEOUT_S = 60.0
DEBUG_IMAGE_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class DemoError(RuntimeError):
    """Ends the demo with one message."""


# Set-up ------------------------------------------------------------------------------------

def share_file(name: str) -> Path:
    """A file of the package's config/: from the source tree, else from the installed share folder."""
    source = PACKAGE_ROOT / "config" / name
    if source.is_file():
        return source
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory("labcl_ros")) / "config" / name
    except PackageNotFoundError:
        raise DemoError(f"config/{name} not found in {PACKAGE_ROOT} nor in an installed labcl_ros") from None


def demo_environment() -> dict[str, str]:
    """This process's environment for the demo, also inherited by the node: an own DDS domain
    unless one is set, discovery on this host, and the large shared-memory Fast DDS profile."""
    env = os.environ
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    profile = str(share_file("fastdds_large_shm.xml"))
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", profile)  # Fast DDS 2.x (Jazzy)
    env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", profile)  # Fast DDS 3.x, as the launch file sets both
    return dict(env)


def prepare_output(out: Path) -> None:
    """An empty output folder; one a previous demo made is cleared, anything else is refused."""
    if out.exists():
        if not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).exists()):
            raise DemoError(f"{out} exists and was not made by the demo; refusing to overwrite it (use --out)")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("made by labcl_ros.tools.demo; a rerun replaces this folder\n")


# Playing and recording ---------------------------------------------------------------------

@dataclass
class Answer:
    """What the node sent back for one stamp."""
    cloud: PointCloud2 | None = None
    markers: MarkerArray | None = None
    received: float | None = None  # monotonic time when both had arrived
    drawn: bool = False  # its debug image is saved


@dataclass
class FrameScore:
    junctions: int
    slots: int
    junction_matches: MatchResult
    slot_matches: MatchResult
    latency_s: float


@dataclass
class Session:
    """What the playing thread and the subscription callbacks share, under `lock`."""
    frame_stamps: set[int]  # the bag's stamps (ns); answers to other stamps are not recorded
    warm_up_stamp: int
    warm_up_answered: bool = False
    sent: dict[int, float] = field(default_factory=dict)  # stamp ns -> monotonic publish time
    answers: dict[int, Answer] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    answered: threading.Condition = field(init=False)

    def __post_init__(self) -> None:
        self.answered = threading.Condition(self.lock)


@dataclass
class DemoRun:
    """A finished demo: a score per played frame (None: not answered) and the node's exit code."""
    scores: list[FrameScore | None]
    node_exit_code: int | None

    @property
    def answered(self) -> list[FrameScore]:
        return [score for score in self.scores if score is not None]

    def pooled(self, kind: str) -> OperatingPoint:
        """Slots or junctions of the answered frames pooled under the PS2.0 protocol; every published
        detection counts (the node published only what passed its threshold)."""
        results = [score.slot_matches if kind == "slots" else score.junction_matches for score in self.answered]
        return operating_point(MatchResult.pool(results), 0.0)

    def latencies_ms(self) -> np.ndarray:
        """Publish to slots received, per answered frame."""
        return np.array([score.latency_s for score in self.answered]) * 1e3


# Reports a frame once its fate is known: (index from 0, frames in all, stem, score or None).
FrameReport = Callable[[int, int, str | None, FrameScore | None], None]


def run_demo(frames: int, rate: float, out: Path, model: Path | None, say: Callable[[str], None],
             on_frame: FrameReport) -> DemoRun:
    """The demo in `out`: `say` gets each step as it starts, `on_frame` each played frame in order."""
    model = (model or default_model_path()).resolve()
    if not model.is_file():
        raise DemoError(f"no model at {model}: the shipped model is made by training "
                        "(labcl_train --config config/train_cpu.yaml); pass --model PATH to use another")
    params = share_file("labcl.yaml")
    prepare_output(out)
    env = demo_environment()

    say(f"{frames} synthetic scenes (seed {DEMO_SEED}) -> {out / 'input_bag'} at {rate:g} Hz; "
        f"ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}")
    generate_dataset(out / "scenes", frames, DEMO_SEED, progress=False)
    make_bag(out / "scenes" / "training", out / "input_bag", "mcap", rate)

    # The node imports this source tree, installed or not; unbuffered, so its log is current.
    node_env = dict(env, PYTHONPATH=os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")])),
                    PYTHONUNBUFFERED="1")
    node = NodeProcess(parameters={"model_path": model, "publish_debug_image": True}, log_path=out / "node.log",
                       env=node_env, params_file=params, own_session=False).start()
    say(f"started labcl_node (pid {node.pid}, model {model.name}, log {out / 'node.log'})")
    try:
        scores = _play_and_record(node, out, params, say, on_frame)
    finally:
        node.stop(timeout=STOP_TIMEOUT_S)
    return DemoRun(scores, node.returncode)


def _play_and_record(node: NodeProcess, out: Path, params: Path, say: Callable[[str], None],
                     on_frame: FrameReport) -> list[FrameScore | None]:
    settings = load_params_file(params)
    with ImageBag(out / "input_bag") as bag:
        frames = list(bag.frames())
    context = rclpy.Context()
    rclpy.init(context=context)
    spinner = BackgroundSpin(SingleThreadedExecutor(context=context))
    try:
        with BagWriter(out / "output_bag", "mcap") as record:
            try:
                # The warm-up frame gets a stamp of its own, a second before the first frame's.
                session = Session({f.stamp_ns for f in frames}, frames[0].stamp_ns - 1_000_000_000)
                client = _make_client(context, session, record, out / "frames",
                                      {f.stamp_ns: f.stem for f in frames})
                spinner.executor.add_node(client)
                spinner.start()
                publisher = client.create_publisher(Image, "image", QoSProfile(depth=5))
                _wait_for_node(node, session, publisher, frames[0], say)
                return _play(node, session, publisher, frames, settings.detector, on_frame)
            finally:
                spinner.stop()  # no callback writes to the bag once it is being closed, even after an error
    finally:
        rclpy.try_shutdown(context=context)


def _make_client(context: rclpy.Context, session: Session, record: BagWriter, frames_dir: Path,
                 stems: dict[int, str | None]) -> Node:
    client = Node("labcl_demo", context=context)
    frames_dir.mkdir()
    record.add_topic("/junctions", "sensor_msgs/msg/PointCloud2")
    record.add_topic("/slots", "visualization_msgs/msg/MarkerArray")

    def stamp_ns(header: Header) -> int:
        return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec

    def on_output(topic: str, msgtype: type, raw: bytes) -> None:
        message = deserialize_message(raw, msgtype)
        stamp = stamp_ns(message.markers[0].header if topic == "slots" else message.header)
        with session.lock:
            if stamp == session.warm_up_stamp:
                session.warm_up_answered = True
                session.answered.notify_all()
            if stamp not in session.frame_stamps:
                return
            record.write(f"/{topic}", time.time_ns(), raw)  # as `ros2 bag record` logs: on arrival
            answer = session.answers.setdefault(stamp, Answer())
            if topic == "slots":
                answer.markers = message
            else:
                answer.cloud = message
            if answer.cloud is not None and answer.markers is not None:
                answer.received = time.monotonic()
            session.answered.notify_all()

    def on_debug(message: Image) -> None:
        stamp = stamp_ns(message.header)
        if stamp not in session.frame_stamps:
            return
        image = decode_raw(message.encoding, message.height, message.width, message.step, message.data,
                           bool(message.is_bigendian))
        name = stems.get(stamp) or f"{message.header.stamp.sec}_{message.header.stamp.nanosec:09d}"
        cv2.imwrite(str(frames_dir / f"{name}.png"), image)
        with session.lock:
            session.answers.setdefault(stamp, Answer()).drawn = True
            session.answered.notify_all()

    reliable = QoSProfile(depth=10)
    client.create_subscription(PointCloud2, JUNCTIONS_TOPIC, lambda raw: on_output("junctions", PointCloud2, raw),
                               reliable, raw=True)
    client.create_subscription(MarkerArray, SLOTS_TOPIC, lambda raw: on_output("slots", MarkerArray, raw),
                               reliable, raw=True)
    client.create_subscription(Image, DEBUG_TOPIC, on_debug, reliable)
    return client


def _image_message(frame: Frame, stamp_ns: int) -> Image:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return raw_image(frame.image, Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame.frame_id))


def _wait_for_node(node: NodeProcess, session: Session, publisher: Publisher, first: Frame,
                   say: Callable[[str], None]) -> None:
    """Send the first frame, under a stamp of its own, until the node answers: then the model is
    loaded and the node subscribes with our publisher's (reliable) QoS."""
    deadline = time.monotonic() + NODE_START_TIMEOUT_S
    say("waiting for labcl_node to load the model and answer")
    while True:
        node.check_alive()
        publisher.publish(_image_message(first, session.warm_up_stamp))
        with session.lock:
            if session.answered.wait_for(lambda: session.warm_up_answered, timeout=1.0):
                return
        if time.monotonic() > deadline:
            raise DemoError(f"labcl_node did not answer within {NODE_START_TIMEOUT_S:.0f} s (see {node.log_path})")


def _play(node: NodeProcess, session: Session, publisher: Publisher, frames: list[Frame],
          config: DetectorConfig, on_frame: FrameReport) -> list[FrameScore | None]:
    """Publish every frame at its recorded time; score the answers as they come, in frame order."""
    start = time.monotonic()
    first_log_time = frames[0].log_time
    scores: list[FrameScore | None] = [None] * len(frames)
    reported = 0

    def report_ready(final: bool) -> None:
        """The frames answered so far, and earlier ones the node dropped (it only ever works on
        the newest frame, so an older frame without an answer never gets one)."""
        nonlocal reported
        with session.lock:
            answers = {k: session.answers.get(f.stamp_ns) for k, f in enumerate(frames)}
            answered = [k for k, answer in answers.items() if answer is not None and answer.received]
        last = len(frames) if final else (answered[-1] + 1 if answered else 0)
        for k in range(reported, last):
            frame, answer = frames[k], answers[k]
            if answer is not None and answer.received is not None:
                scores[k] = score_answer(frame, answer, session.sent[frame.stamp_ns], config)
            on_frame(k, len(frames), frame.stem, scores[k])
        reported = max(reported, last)

    for frame in frames:
        delay = start + (frame.log_time - first_log_time) / 1e9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        node.check_alive()
        message = _image_message(frame, frame.stamp_ns)
        with session.lock:
            session.sent[frame.stamp_ns] = time.monotonic()
        publisher.publish(message)
        report_ready(final=False)
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    last = frames[-1].stamp_ns
    with session.lock:
        session.answered.wait_for(lambda: session.answers.get(last, Answer()).received,
                                  timeout=max(0.0, deadline - time.monotonic()))
        session.answered.wait_for(lambda: all(a.drawn for a in session.answers.values() if a.received),
                                  timeout=DEBUG_IMAGE_TIMEOUT_S)
    report_ready(final=True)
    return scores


# Scoring -----------------------------------------------------------------------------------

def score_answer(frame: Frame, answer: Answer, sent: float, config: DetectorConfig) -> FrameScore:
    """The node's answer to `frame` against the frame's label, with the PS2.0 matching rules."""
    height, width = frame.image.shape[:2]
    points = cloud_points(answer.cloud)
    # The cloud carries pixels (u, v) and a REP 103 yaw; back to the normalised image frame.
    angle = np.arctan2(-np.cos(points["yaw"]), -np.sin(points["yaw"]))  # inverse of pixel_yaw_to_vehicle
    predicted = Junctions(points["u"] / width, points["v"] / height,
                          np.arctan2(np.sin(angle) / height, np.cos(angle) / width), points["shape"], points["score"])
    polygons = [m for m in answer.markers.markers if m.ns == "slots"]
    ends = np.array([[*_metres_to_normalised(m.points[0], config, width, height),
                      *_metres_to_normalised(m.points[1], config, width, height)] for m in polygons]).reshape(-1, 4)
    evaluation = EvalConfig()
    truth = parse_label(frame.label or {}, (width, height), frame.stem or "label")
    junction_matches = match_junctions(predicted, truth.junctions, evaluation)
    # Markers carry no score; every published slot passed the node's thresholds.
    slot_matches = match_slots(ends, np.ones(len(ends)), slot_ends(truth.junctions, truth.slots), evaluation)
    return FrameScore(len(predicted), len(ends), junction_matches, slot_matches, answer.received - sent)


def _metres_to_normalised(point: Point, config: DetectorConfig, width: int, height: int) -> tuple[float, float]:
    """The inverse of geometry.pixels_to_vehicle, normalised by the image size."""
    u0, v0 = origin_pixel(config.geometry, (width, height))
    u = u0 - point.y / config.geometry.metres_per_pixel
    v = v0 - point.x / config.geometry.metres_per_pixel
    return u / width, v / height
