"""The real `labcl_node` process (colcon-installed, started as `ros2 run` does) over real DDS in
this session's isolated ROS_DOMAIN_ID: fuzzed frames, overload, a short soak, a camera that dies
and comes back, bad parameters while frames flow, signals during inference, a missing GPU and
untrusted model files. The figures (latency, memory) come from `labcl_ros.tools.stress`, which
runs the minute-long and 10,000-frame forms; here no assertion depends on the machine's speed:
where the model must be busy, the test holds its forward pass (forward_gate.py), and every wait
is for a condition (generous timeouts only for failing instead of hanging)."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from labcl_ros.harness.frames import COMPRESSED_KINDS, RAW_KINDS, good_message, scene_image
from labcl_ros.harness.node_process import NodeProcess
from labcl_ros.harness.stress import (
    ANSWER_TIMEOUT_S,
    RunOptions,
    accounted,
    counter_change,
    fuzz,
    publish_at_rate,
    running_node,
    settle,
    stream,
    wait_until_answering,
)

# Every kind of bad frame the generator makes lands in one of these reject reasons of the node.
RAW_REASONS = {"rejected_unsupported_encoding", "rejected_zero_size", "rejected_step_too_small",
               "rejected_data_too_short"}
COMPRESSED_REASONS = {"rejected_undecodable", "rejected_format_mismatch", "rejected_unsupported_format",
                      "rejected_too_large"}
# Frames sent while one is held in the model: the node's subscription depth (sensor-data QoS),
# so none can be lost on the way and the node receives exactly this many.
BURST = 5
STOP_TIMEOUT_S = 60.0  # a node that ignores a signal hangs for ever; a busy one takes seconds
START_TIMEOUT_S = 180.0  # several processes importing torch side by side on a busy machine


@pytest.mark.parametrize("compressed", [False, True], ids=["raw", "compressed"])
def test_fuzzed_frames_are_rejected_counted_and_the_node_keeps_answering(run_options: RunOptions,
                                                                         compressed: bool) -> None:
    run_options.compressed = compressed
    result = fuzz(run_options, cases=1000, rate_hz=500.0, good_after=5)
    counters = result["node_counters"]
    expected_reasons = COMPRESSED_REASONS if compressed else RAW_REASONS

    assert result["kinds"] == sorted(COMPRESSED_KINDS if compressed else RAW_KINDS)
    assert result["node_alive_after_fuzz"], result
    assert result["good_answered_after"] == result["good_sent_after"], result
    assert result["answers_to_bad_frames"] == 0, result
    assert accounted(counters), counters
    # No malformed frame is ever processed: outputs come from the good frames only.
    assert counters["frames_processed"] <= result["good_sent_during"] + result["good_sent_after"]
    # The flood lets the node drop any frame for a newer one, so which reasons it counted there
    # depends on speed; each kind sent alone afterwards is rejected, for one of the reasons.
    reasons = {key for key, count in counters.items() if key.startswith("rejected_") and count > 0}
    assert reasons <= expected_reasons, counters
    by_kind = result["reject_reason_by_kind"]
    assert sorted(by_kind) == result["kinds"] and set(by_kind.values()) == expected_reasons, by_kind


def test_overload_drops_old_frames_instead_of_queueing(run_options: RunOptions, forward_gate) -> None:
    """BURST frames arrive while one is inside the model (held there by the test): when it is
    let go, the node answers the newest of them and drops the others. A queue would answer all
    BURST, a node keeping the oldest would answer the first."""
    gate = forward_gate("overload")
    run_options.command = gate.command(run_options.command)
    frames = [good_message(scene_image(run_options.size, seed), False) for seed in range(2)]
    with running_node(run_options, depth=BURST + 1) as (node, driver):
        before = driver.latest_diagnostics()
        passes = gate.entered()
        gate.hold()
        held = driver.publish(frames[0])
        assert gate.wait_entered(passes + 1, ANSWER_TIMEOUT_S), node.log()[-2000:]
        burst = [driver.publish(frames[1]) for _ in range(BURST)]
        assert driver.wait_for(lambda: counter_change(before, driver.latest_diagnostics())["frames_received"]
                               == 1 + BURST, ANSWER_TIMEOUT_S), driver.latest_diagnostics()
        assert gate.entered() == passes + 1  # nothing else reached the model meanwhile
        gate.release()
        counters = counter_change(before, settle(driver, burst[-1]))
        assert node.alive()
    assert counters == {"frames_received": 1 + BURST, "frames_processed": 2, "frames_dropped": BURST - 1,
                        "frames_rejected": 0}, counters
    assert driver.answer_order == [held, burst[-1]]  # the newest frame answered last, nothing after it


def test_short_soak_answers_every_frame_with_flat_memory(run_options: RunOptions) -> None:
    """150 camera-sized (600 x 600 bgr8, 1 MB) frames at camera rate. How many the node answers
    depends on its speed; that each is answered or counted, in order, does not. A node that kept
    every frame would grow by 150 MB; the bound is half of that and far over allocator noise."""
    run_options.size = 600
    run_options.depth = 5  # as sensor-data QoS: a reliable writer of depth 1 loses 1 MB frames under load
    result = stream(run_options, rate_hz=30.0, count=150, duration=None)
    counters = result["node_counters"]

    assert result["node_alive"]
    assert accounted(counters) and counters["frames_rejected"] == 0, counters
    assert counters["frames_received"] <= result["frames_sent"], result
    assert 0 < result["frames_answered"] == counters["frames_processed"], result
    assert result["last_answer_frames_before_end"] == 0, result  # the newest frame answered, last
    assert result["answers_in_stamp_order"], result
    assert result["rss_growth_mb"] is not None and result["rss_growth_mb"] < 75, result
    print("soak (test form):", {k: result[k] for k in ("frames_sent", "frames_answered", "latency_first_tenth_ms",
                                                        "latency_last_tenth_ms", "rss_growth_mb")})


@pytest.fixture(scope="module")
def shared_node(module_options: RunOptions):
    """One node for the fault tests below, started with device:=cuda (on a machine without CUDA,
    which the fallback test checks)."""
    options = dataclasses.replace(module_options, device="cuda" if not torch.cuda.is_available() else "cpu")
    with running_node(options) as (node, driver):
        yield node, driver


def _camera(namespace: str, reliable: bool, env: dict[str, str]) -> subprocess.Popen:
    """A stand-in camera driver in its own process."""
    command = [sys.executable, "-m", "labcl_ros.tools.stress", "publish", "--namespace", namespace,
               "--size", "128", "--rate", "20"] + ([] if reliable else ["--best-effort"])
    return subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_camera_process_dies_and_comes_back(shared_node, module_options: RunOptions) -> None:
    """A reliable camera is killed outright, a best-effort one starts (the node must resubscribe
    to hear it), dies too, then frames come from this process again."""
    node, driver = shared_node
    driver.set_publisher(None)
    for reliable in (True, False):
        before = len(driver.answer_order)
        camera = _camera(driver.namespace, reliable, module_options.env)
        try:
            assert driver.wait_for(lambda b=before: len(driver.answer_order) >= b + 5, ANSWER_TIMEOUT_S), (
                f"no answers from a {'reliable' if reliable else 'best-effort'} camera:\n{node.log()[-2000:]}")
        finally:
            camera.kill()  # SIGKILL: no goodbye on the DDS graph
            camera.wait()
    assert "resubscribing" in node.log()
    driver.set_publisher(True)
    # Again until one is answered: the node may resubscribe as the killed cameras leave the graph.
    wait_until_answering(node, driver, good_message(scene_image(128), False), ANSWER_TIMEOUT_S)
    assert node.alive()


BAD_PARAMETERS = [
    ("decode.score_threshold", 1.5),  # out of range
    ("decode.score_threshold", float("nan")),
    ("decode.score_threshold", "high"),  # wrong type
    ("decode.nms_distance", -0.1),
    ("slots.perpendicular_min_sq", 0.5),  # larger than perpendicular_max_sq
    ("geometry.metres_per_pixel", 0.0),
    ("geometry.metres_per_pixel", float("inf")),
    ("slots.depth_parallel_m", True),
    ("model_path", "/tmp/other.pt"),  # read only
    ("device", "cuda"),
    ("compressed", True),
    ("no_such_parameter", 1.0),
]


def _set(client, name: str, value) -> tuple[bool, str]:
    from rclpy.parameter import Parameter

    future = client.set_parameters([Parameter(name, value=value)])
    deadline = time.perf_counter() + ANSWER_TIMEOUT_S
    while not future.done() and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert future.done(), f"no answer to setting {name}"
    result = future.result().results[0]
    return result.successful, result.reason


def test_bad_parameters_are_refused_while_frames_flow(shared_node, module_options: RunOptions) -> None:
    from rclpy.parameter_client import AsyncParameterClient

    node, driver = shared_node
    driver.set_publisher(True)
    frames = [good_message(scene_image(128, seed), False) for seed in range(2)]
    wait_until_answering(node, driver, frames[0], ANSWER_TIMEOUT_S)  # the new publisher is matched
    client = AsyncParameterClient(driver.node, f"{driver.namespace}/labcl_node")
    assert client.wait_for_services(timeout_sec=ANSWER_TIMEOUT_S)
    streamed: list[int] = []
    done = threading.Event()

    def stream_until_done() -> None:
        while not done.is_set():
            streamed.extend(publish_at_rate(driver, frames, 30.0, count=10))

    streaming = threading.Thread(target=stream_until_done, daemon=True)
    streaming.start()
    refused = {}
    try:
        for _ in range(5):  # each bad value several times, interleaved with frames
            for name, value in BAD_PARAMETERS:
                ok, reason = _set(client, name, value)
                assert not ok, f"{name} = {value!r} was accepted"
                assert reason, f"{name} = {value!r} refused without a reason"
                refused[name] = reason
        ok, reason = _set(client, "decode.score_threshold", 0.3)
        assert ok, reason
    finally:
        done.set()
        streaming.join()

    future = client.get_parameters(["decode.score_threshold", "slots.perpendicular_min_sq",
                                    "geometry.metres_per_pixel", "model_path"])
    assert driver.wait_for(future.done, ANSWER_TIMEOUT_S)
    values = [v.double_value if v.type == 3 else v.string_value for v in future.result().values]
    assert values == [0.3, 0.044771278151623496, 10.0 / 600.0, module_options.model]
    assert "perpendicular_max_sq" in refused["slots.perpendicular_min_sq"]
    assert node.alive()
    # Answering meanwhile, and after all the refusals. Not every frame: the node resubscribes
    # when the cameras killed before leave the graph, and a frame sent then is lost.
    assert driver.wait_for(lambda: any(driver.answered(s) for s in streamed), ANSWER_TIMEOUT_S)
    wait_until_answering(node, driver, frames[0], ANSWER_TIMEOUT_S)
    assert "Traceback" not in node.log()


def test_sigint_and_sigterm_during_inference_exit_cleanly(run_options: RunOptions, forward_gate) -> None:
    """Two nodes, each with a frame inside the model (held there by the test) and another on its
    way: one gets SIGINT, the other SIGTERM. The held forward pass ends only once the signal has
    shut the ROS context down, so the frame finishes with nowhere left to publish. Both exit 0
    with nothing but INFO in their logs."""
    frames = [good_message(scene_image(run_options.size, seed), False) for seed in range(2)]
    gates = {name: forward_gate(name) for name in ("sigint", "sigterm")}
    with running_node(dataclasses.replace(run_options, command=gates["sigint"].command(run_options.command)),
                      namespace="/sigint") as (sigint_node, sigint_driver), \
            running_node(dataclasses.replace(run_options, command=gates["sigterm"].command(run_options.command)),
                         namespace="/sigterm") as (sigterm_node, sigterm_driver):
        for gate, node, driver in ((gates["sigint"], sigint_node, sigint_driver),
                                   (gates["sigterm"], sigterm_node, sigterm_driver)):
            passes = gate.entered()
            gate.hold()
            driver.publish(frames[0])
            assert gate.wait_entered(passes + 1, ANSWER_TIMEOUT_S), node.log()[-2000:]
            driver.publish(frames[1])
        results = {}
        for name, node, sig in (("SIGINT", sigint_node, signal.SIGINT), ("SIGTERM", sigterm_node, signal.SIGTERM)):
            results[name] = (*node.stop(sig, timeout=STOP_TIMEOUT_S), node.log())
    for name, (code, seconds, log) in results.items():
        print(f"{name}: exit code {code} after {seconds:.2f} s")
        assert code == 0, (name, log[-2000:])
        for bad in ("Traceback", "ERROR", "frame failed", "context is invalid"):
            assert bad not in log, (name, log[-2000:])


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_asked_for_but_missing_falls_back_to_the_cpu(shared_node) -> None:
    node, driver = shared_node
    assert "device:=cuda" in " ".join(node.ros_arguments())
    assert driver.next_diagnostics()["device"] == "cpu"
    log = node.log()
    assert "CUDA is not available" in log and "running on the CPU" in log


class _CreatesMarker:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_the_node_refuses_to_start_with_one_clear_error(run_options: RunOptions, tmp_path: Path,
                                                        tiny_checkpoint: Path) -> None:
    """A missing model, a checkpoint with a pickled payload, a device name that is none, a params
    file with a typo, malformed YAML or a wrong type, CUDA required but missing: each a process
    exiting with one message (they start side by side)."""
    marker = tmp_path / "pwned"
    payload = torch.load(tiny_checkpoint, weights_only=True)
    payload["metadata"]["note"] = _CreatesMarker(marker)
    evil = tmp_path / "evil.pt"
    torch.save(payload, evil)
    typo = tmp_path / "typo.yaml"  # a tuning that would silently not apply
    typo.write_text("/**:\n  ros__parameters:\n    decode:\n      scor_threshold: 0.3\n")
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("/**:\n  ros__parameters:\n    decode: {score_threshold: 0.3\n")
    wrong_type = tmp_path / "wrong_type.yaml"
    wrong_type.write_text("/**:\n  ros__parameters:\n    decode:\n      score_threshold: high\n")
    model = {"model_path": str(tiny_checkpoint)}
    cases = {  # name: parameters, params file, exit code, message
        "missing": ({"model_path": str(tmp_path / "absent.pt")}, None, 1, "absent.pt: checkpoint file not found"),
        "malicious": ({"model_path": str(evil)}, None, 1, "evil.pt: refused, it holds pickled objects"),
        "device_name": ({**model, "device": "gpu0"}, None, 1, "device must be"),
        "params_typo": (model, typo, 1, "unknown parameter 'decode.scor_threshold'"),
        "params_malformed": (model, malformed, 2, f"Couldn't parse params file: '--params-file {malformed}'"),
        "params_type": (model, wrong_type, 1, "'decode.score_threshold' to 'high' of type 'STRING'"),
    }
    if not torch.cuda.is_available():
        cases["cuda_required"] = ({**model, "device": "cuda", "require_device": True}, None, 1,
                                  "device 'cuda' was required but CUDA is not available")
    run_options.log_dir.mkdir(parents=True, exist_ok=True)
    nodes = {}
    for name, (parameters, params_file, _, _) in cases.items():
        command = run_options.command + (["--ros-args", "--params-file", str(params_file)] if params_file else [])
        nodes[name] = NodeProcess(command, f"/refuse_{name}", {"device": "cpu", **parameters},
                                  run_options.log_dir / f"{name}.log", run_options.env)
        nodes[name].start()
    for name, (_, _, expected_code, expected) in cases.items():
        node = nodes[name]
        try:
            code = node.process.wait(START_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = "still running"
        finally:
            node.stop(signal.SIGKILL)
        log = node.log()
        assert code == expected_code, (name, log)
        assert expected in log and "Traceback" not in log, (name, log)
    assert not marker.exists()
