"""labcl_ros.harness.demo: how the demo scores the node's answer to a frame against its label."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from labcl_ros.bag.reader import Frame
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import label_dict, parse_label
from labcl_ros.detector import Detection
from labcl_ros.harness.demo import Answer, DemoRun, score_answer
from labcl_ros.ros.messages import junction_cloud, slot_markers
from labcl_ros.structures import Junctions, Slots
from labcl_ros.vehicle_frame import VehicleFrame


def test_scoring_recovers_labels_through_the_node_messages() -> None:
    """An answer that repeats the label must score every junction and slot as found, on a
    non-square image with a shifted frame origin (the demo inverts the node's geometry)."""
    width, height = 640, 480
    junctions = Junctions(x=[0.2, 0.2, 0.7, 0.5], y=[0.3, 0.6, 0.3, 0.8], direction=[0.0, 0.1, np.pi, -1.0],
                          shape=[0, 0, 1, 0], score=[1.0] * 4)
    pairs = np.array([[0, 1], [2, 3]])
    label = label_dict(junctions, pairs, (width, height))
    truth = parse_label(label, (width, height))
    config = DetectorConfig()
    config.geometry.metres_per_pixel = 0.02
    config.geometry.origin_u = 100.0
    xy = truth.junctions.xy
    polygons = np.stack([np.stack([xy[a], xy[b], xy[b] + 0.1, xy[a] + 0.1]) for a, b in pairs])
    detection = Detection(truth.junctions, Slots(pairs[:, 0], pairs[:, 1], [0.9, 0.8], [0, 1], polygons),
                          (width, height))
    header = Header(stamp=Time(sec=3, nanosec=4), frame_id="base_link")
    result = VehicleFrame.from_detection(detection, config)
    answer = Answer(junction_cloud(result, header), slot_markers(result, header), 10.25)
    frame = Frame(0, 0, 3, 4, "avm", np.zeros((height, width, 3), np.uint8), "scene", label)
    score = score_answer(frame, answer, 10.0, config)
    assert (score.junctions, score.slots) == (4, 2)
    assert score.junction_matches.true_positive.all() and score.junction_matches.num_labels == 4
    assert score.slot_matches.true_positive.all() and score.slot_matches.num_labels == 2
    assert score.latency_s == pytest.approx(0.25)
    # The same answer against a label with the slots reversed (b, a) finds no slot.
    reversed_label = dict(label, slots=[[b, a, 1, 90.0] for a, b, *_ in label["slots"]])
    frame.label = reversed_label
    reversed_score = score_answer(frame, answer, 10.0, config)
    assert not reversed_score.slot_matches.true_positive.any()

    # The summary pools the answered frames; an unanswered one counts in neither.
    run = DemoRun([score, None, reversed_score], node_exit_code=0)
    slots, junctions = run.pooled("slots"), run.pooled("junctions")
    assert (slots.true_positives, slots.false_positives, slots.false_negatives) == (2, 2, 2)
    assert (junctions.true_positives, junctions.false_negatives) == (8, 0)
    assert run.latencies_ms() == pytest.approx([250.0, 250.0])
