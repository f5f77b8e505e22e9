"""`labcl_bench`: how fast detection runs here, stage by stage, and against what the machine allows.

  labcl_bench                                  the shipped model
  labcl_bench --model PATH                     any checkpoint
  labcl_bench --config config/train_ps2.yaml   the architecture of a training config
  labcl_bench --backbone resnet50 --input-size 512
  labcl_bench --image-motion --psdet ../shared/psdet   image ego-motion methods on real drives
  labcl_bench --tracking                       the tracker alone on a synthetic drive

Prints per-stage latency (median and 95th percentile after a warm-up), frames per second at
batch 1 and the best replay batch, peak resident memory, parameters and FLOPs of the inference
network, the measured matrix-multiply rate and the forward pass as a multiple of the time its
FLOPs take at that rate, and decoding and the slot rules against the per-pair Python reference.
`--json FILE` writes the same figures; `--ablation` times each CPU option of the torch backend.
`--image-motion` instead compares the image ego-motion methods of `labcl_ros.tracking` against
the label-aligned motion of consecutive PSDet strips, with their time per frame on one core.
The stage table includes the node's tracking work (detection down to the candidate threshold,
the image motion estimate, the tracker, the track messages) on a synthetic drive; `--node` runs
the node with tracking on and off (`--node-tracking`). `--tracking` instead times the tracker
alone (Tracker.update, and TrackingPipeline.step without the detector on odometry and on image
motion) on a synthetic drive's detections, by the number of live tracks.
Speed does not depend on the weights, so random weights time the same as trained ones.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from labcl_ros.backends import BACKENDS, PRECISIONS, BackendUnavailableError, TorchOptions
from labcl_ros.config import ConfigError
from labcl_ros.detector import DeviceError
from labcl_ros.harness.image_motion import ImageMotionBenchError, run_image_motion_bench
from labcl_ros.harness.inference import (
    NODE_TRACKING,
    BenchError,
    InferenceBenchOptions,
    run_inference_bench,
    run_training_bench,
)
from labcl_ros.harness.node_latency import NodeLatencyError
from labcl_ros.harness.tracking import MAX_NODE_FRAMES, TrackingBenchError, TrackingBenchOptions, run_tracking_bench
from labcl_ros.imaging import SUPPORTED_ENCODINGS
from labcl_ros.model.checkpoint import CheckpointError
from labcl_ros.ros.fastdds import large_shm_profile

PROG = "labcl_bench"
DEFAULT_TRAIN_CONFIG = "config/train_cpu.yaml"


def inference_options(args: argparse.Namespace) -> InferenceBenchOptions:
    return InferenceBenchOptions(
        model=args.model, config=args.config, backbone=args.backbone, input_size=args.input_size,
        backend=args.backend, device=args.device, threads=args.threads, runs=args.runs, warmup=args.warmup,
        torch_options=TorchOptions(fuse_batchnorm=not args.no_fuse_bn, channels_last=not args.no_channels_last,
                                   precision=args.precision),
        batch_sizes=args.batch_sizes, encoding=args.encoding, image=args.image, ablation=args.ablation,
        node=args.node, node_tracking=args.node_tracking, fastdds_profile=args.fastdds_profile,
        node_rate=args.node_rate)


def tracking_options(args: argparse.Namespace) -> TrackingBenchOptions:
    frames = args.tracking_frames
    return TrackingBenchOptions(frames=frames, image_frames=min(frames, MAX_NODE_FRAMES),
                                warmup=min(args.warmup, frames - 1))


def _timing_row(name: str, timing: dict[str, float], width: int = 28) -> str:
    return f"{name:{width}s} {timing['median_ms']:10.3f} {timing['p95_ms']:10.3f} {timing['min_ms']:10.3f}"


def format_train(report: dict[str, Any]) -> str:
    train, machine = report["train"], report["machine"]
    return "\n".join([
        f"{PROG} --train ({report['preliminary']})",
        f"machine   {machine['cpu']}, {machine['threads']} threads, bf16 on the CPU: {machine['cpu_bf16']}",
        f"config    {train['config']}: batch {train['batch_size']} x {train['views']} views, {train['steps']} steps",
        f"fp32 step        {train['reference_step_ms']:8.1f} ms median "
        f"{train['reference_images_per_s']:6.2f} images/s",
        f"fast step (amp)  {train['fast_step_ms']:8.1f} ms median {train['images_per_s']:6.2f} images/s"
        + ("" if train["fast_bf16"] else " (network in fp32: this CPU has no native bf16)"),
        f"speedup          {train['speedup']:.2f}x (target {train['target_speedup']}x)",
        f"loss, fp32 / fast: first step {train['loss_first'][0]:.4f} / {train['loss_first'][1]:.4f}, "
        f"last {train['loss_last'][0]:.4f} / {train['loss_last'][1]:.4f}, "
        f"mean relative difference {train['loss_mean_relative_difference']:.4f}",
    ])


def format_report(report: dict[str, Any]) -> str:
    model, machine, stages = report["model"], report["machine"], report["stages_ms"]
    lines = [
        f"{PROG} ({report['preliminary']})",
        f"model     {model['backbone']} at {model['input_size']} px, grid {model['grid_size']}: "
        f"{model['parameters'] / 1e6:.2f} M parameters, {model['gflops']:.2f} GFLOPs per image",
        f"weights   {model['weights']}",
        f"backend   {', '.join(f'{k}={v}' for k, v in report['backend'].items())}",
        f"machine   {machine['cpu']}, {machine['threads']} threads, {machine['device']}, bf16 on the CPU: "
        f"{machine['cpu_bf16']}",
        f"image     {report['image']['size'][0]} x {report['image']['size'][1]} {report['image']['encoding']} "
        f"{report['image']['source']}, "
        f"{report['image']['junctions_found']} junctions found",
        "",
        f"{'stage':28s} {'median ms':>10s} {'p95 ms':>10s} {'min ms':>10s}",
    ]
    messages = report["message_building_ms"]
    rows = {**stages, **({"message_building": messages} if isinstance(messages, dict) else {})}
    for name, timing in rows.items():
        lines.append(_timing_row(name, timing))
    if not isinstance(messages, dict):
        lines.append(f"message_building             {messages}")
    tracking = report["tracking_stages"]
    sources = ", ".join(f"{k} {v}" for k, v in tracking["motion_from"].items())
    lines.append(f"with tracking (the node's default), over {tracking['frames']} frames in turn: motion from "
                 f"{sources}; live tracks {tracking['live_tracks']['median']:.0f} at the median, "
                 f"{tracking['resets']} resets")
    for name, timing in tracking["stages_ms"].items():
        lines.append(_timing_row(f"  {name}", timing))
    track_messages = tracking["track_messages_ms"]
    lines.append(_timing_row("  track_message_building", track_messages) if isinstance(track_messages, dict)
                 else f"  track_message_building     {track_messages}")
    fps, bound = report["fps"], report["forward_vs_matmul_bound"]
    by_batch = ", ".join(f"{k}: {v:.1f}" for k, v in fps["by_batch"].items())
    lines += [
        "",
        f"frames per second   batch 1 (detect): {fps['batch_1']:.1f}; replay batches {by_batch}; "
        f"best batch {fps['best_batch']} ({fps['best_batch_fps']:.1f})",
        f"matmul {bound['precision']}        {machine['matmul_gflops_' + bound['precision']]:.1f} GFLOP/s median, "
        f"{machine['matmul_gflops_' + bound['precision'] + '_best']:.1f} best run",
        f"forward vs matmul   {bound['forward_median_ms']:.2f} ms against {bound['bound_ms']:.2f} ms for its FLOPs "
        f"at the median matmul rate: {bound['ratio']:.2f}x; best runs {bound['ratio_best_runs']:.2f}x "
        f"(target <= {bound['target']}x)",
        "",
        "decoding and slot rules against the per-pair Python reference (median ms, speed-up):",
    ]
    for row in report["rules_vs_reference"]:
        lines.append(f"  {row['junctions']:2d} junctions, {row['slots']:2d} slots: "
                     f"decode {row['decode_ms']:.3f} vs {row['decode_reference_ms']:.3f} "
                     f"({row['decode_speedup']:.1f}x), slots {row['slots_ms']:.3f} vs "
                     f"{row['slots_reference_ms']:.3f} ({row['slots_speedup']:.1f}x)")
    lines += ["", "slot rules alone (median ms: infer_slots, its scalar and vectorised paths, the reference; "
                  "'slower' where infer_slots loses):"]
    for row in report["slot_rules"]:
        verdict = "" if row["speedup"] >= 1.0 else "  slower"
        lines.append(f"  {row['junctions']:2d} junctions, {row['slots']:2d} slots, {row['path']:10s} "
                     f"{row['infer_slots_ms']:.4f} (scalar {row['scalar_ms']:.4f}, vectorised "
                     f"{row['vectorised_ms']:.4f}) vs {row['reference_ms']:.4f} ({row['speedup']:.2f}x){verdict}")
    if report["ablation"]:
        lines += ["", f"{'forward ablation':50s} {'median ms':>10s} {'p95 ms':>10s} {'min ms':>10s} "
                      f"{'max |diff|':>11s}"]
        for row in report["ablation"]:
            lines.append(f"{row['variant']:50s} {row['median_ms']:10.3f} {row['p95_ms']:10.3f} {row['min_ms']:10.3f} "
                         f"{row['max_abs_diff']:11.2e}")
    node = report["node"]
    if isinstance(node, str):
        lines += ["", f"node      {node}"]
    else:
        lines += ["", f"node      {node['image']}, {node['frames']} frames in turn, {node['backend']} backend, "
                      f"published to its outputs received (Fast DDS profile: {node['fastdds_profile']}):"]
        for mode, run in node["by_tracking"].items():
            closed, open_loop, in_node = run["closed_loop_ms"], run["open_loop"], run["in_node_median_ms"]
            if isinstance(in_node, dict):
                in_node = (f"frame received to last output published {in_node['frame']:.2f} ms, detect "
                           f"{in_node['detect']:.2f} ms")
            lines += [
                f"  tracking {mode:3s} ({', '.join(run['answers'])}):",
                f"          closed loop {closed['median_ms']:.2f} ms median, {closed['p95_ms']:.2f} ms p95 "
                f"({run['closed_loop_fps']:.1f} frames per second; target >= {run['targets']['fps']:.0f})",
                f"          open loop at {open_loop['rate_hz']:.0f} Hz: {open_loop['answered']} of {open_loop['sent']} "
                f"answered, {open_loop['answered_per_second']:.1f} per second"
                + (f", {open_loop['latency_ms']['median_ms']:.2f} ms median" if "latency_ms" in open_loop else ""),
                f"          in the node (its /diagnostics, medians): {in_node}",
                "          added over the same stages in this process: "
                + (f"{run['added_over_detector_median_ms']:.2f} ms median" if run["added_over_detector_median_ms"]
                   is not None else f"not compared (the node ran the {run['backend']} backend)")
                + f" (target <= {run['targets']['added_median_ms']:.0f})",
            ]
    if "paper_rtx4090_ms" in report:
        paper = report["paper_rtx4090_ms"]
        lines.append(f"paper     ResNet-50 at 512 px: {paper['paper']} ms on an RTX 4090; "
                     f"here {paper['detect_median_ms']:.2f} ms (detect)")
    peak = ", ".join(f"{k.replace('_', ' ')} {v:.0f} MB" for k, v in report["peak_resident_mb"].items())
    lines.append(f"peak resident memory: {peak}")
    return "\n".join(lines)


def format_image_motion(report: dict[str, Any]) -> str:
    machine, labels = report["machine"], report["labels"]
    drives = ", ".join(f"{d['name']} ({d['strips']})" for d in report["drives"])
    scatter = "-" if labels["median_residual_px"] is None else f"{labels['median_residual_px']:.2f}"
    lines = [
        f"{PROG} --image-motion (default method: {report['default_method']})",
        f"machine   {machine['cpu']}, OpenCV {machine['opencv']} on {machine['opencv_threads']} thread",
        f"drives    {drives} strips" + (f"; {len(report['skipped'])} files skipped" if report["skipped"] else ""),
        f"labels    pairs {labels['continuous']} continuous, {labels['cut']} cuts, {labels['ambiguous']} ambiguous, "
        f"{labels['disputed']} disputed, {labels['unlabelled']} unlabelled; matched labels lie {scatter} px "
        "(median) from the labels' own fit, the floor of the errors",
        "",
        f"{'method':7s} {'drive':40s} {'cont.':>5s} {'<=3px':>6s} {'<=5px':>6s} {'median':>7s} {'cont.':>6s} "
        f"{'cuts':>4s} {'cuts':>5s} {'jumps':>5s} {'jumps':>5s} {'ms':>5s} {'ms':>6s}",
        f"{'':7s} {'':40s} {'':5s} {'':6s} {'':6s} {'px':>7s} {'flag':>6s} {'':4s} {'flag':>5s} {'':5s} {'flag':>5s} "
        f"{'strip':>5s} {'600px':>6s}  600px fastest; refusals of continuous pairs",
    ]

    def cell(value: float | None, spec: str, width: int) -> str:
        return f"{'-':>{width}s}" if value is None else f"{value:{width}{spec}}"

    for method, row in report["methods"].items():
        for name, figures in [("all", row), *row["drives"].items()]:
            lines.append(
                f"{method:7s} {name:40s} {figures['continuous']:5d} {cell(figures['within_3px'], '.3f', 6)} "
                f"{cell(figures['within_5px'], '.3f', 6)} {cell(figures['median_error_px'], '.2f', 7)} "
                f"{cell(figures['continuous_refused'], '.3f', 6)} {figures['cuts']:4d} "
                f"{cell(figures['cuts_refused'], '.2f', 5)} {figures['jumps']:5d} "
                f"{cell(figures['jumps_refused'], '.2f', 5)} {cell(figures['ms_per_frame'], '.2f', 5)} "
                + (f"{row['ms_per_600px_frame']:6.2f}  {row['ms_per_600px_frame_min']:.2f}; " if name == "all" else "")
                + ", ".join(f"{reason} {count}" for reason, count in sorted(figures["continuous_reasons"].items())))
    lines += ["", "<=3px, <=5px, median: over the continuous pairs, a refused one counting as beyond any bound; "
                  "flag: the share refused of the continuous pairs, of the cuts the labels show, and of jumps "
                  "to another drive (a strip of one drive, then one of another); ms: median update() time on a "
                  "strip and on a 600 x 600 view"]
    return "\n".join(lines)


def format_tracking(report: dict[str, Any]) -> str:
    machine, stream, tracker = report["machine"], report["stream"], report["tracker"]
    found = stream["detections_per_frame"]
    stand_in = stream["stand_in"]
    targets = report["targets"]
    lines = [
        f"{PROG} --tracking (target: the tracker <= {targets['tracker_ms']:.0f} ms at {targets['tracks']} tracks)",
        f"machine   {machine['cpu']}, OpenCV {machine['opencv']} on {machine['opencv_threads']} thread, "
        f"numpy {machine['numpy']}",
        f"stream    synthetic drive (seed {stream['seed']}), {stream['drive_frames']} frames at "
        f"{stream['rate_hz']:g} Hz, {stream['speed_m_s']:g} m/s; its labels as detections: recall "
        f"{stand_in['recall']:g}, "
        f"{stand_in['false_per_frame']:g} false a frame, {stand_in['scatter_px']:g} px scatter, "
        f"{stand_in['weak_share']:g} under the threshold; {found['median']:.0f} junctions a frame "
        f"({found['min']} to {found['max']}); {stream['warmup']} frames of warm-up",
        "",
        f"{'per call':44s} {'median ms':>10s} {'p95 ms':>10s} {'min ms':>10s} {'calls':>6s} {'live tracks':>12s}",
    ]

    def row(name: str, timing: dict[str, float], live: str) -> str:
        return f"{_timing_row(name, timing, 44)} {timing['runs']:6d} {live:>12s}"

    def spread(live: dict[str, float]) -> str:
        return f"{live['median']:.0f} ({live['min']}-{live['max']})"

    lines.append(row("Tracker.update", tracker["update_ms"], spread(tracker["live_tracks"])))
    for band, timing in tracker["by_live_tracks"].items():
        lines.append(row(f"  with {band} live tracks", timing, f"{timing['median_tracks']:.0f}"))
    for key in ("pipeline_odometry", "pipeline_image"):
        run = report[key]
        lines.append(row(f"TrackingPipeline.step, {run['motion_source']} motion", run["step_ms"],
                         spread(run["live_tracks"])))
        for name, timing in run["stages_ms"].items():
            lines.append(row(f"  {name}" + (" (600 x 600 view)" if name == "motion" and key == "pipeline_image"
                                            else ""), timing, ""))
    messages = report["track_messages_ms"]
    lines.append(row("track messages (4, as the node builds them)", messages, "")
                 if isinstance(messages, dict) else f"track messages                               {messages}")
    sources = "; ".join(f"{report[key]['motion_source']} run: " + ", ".join(
        f"{name} {count}" for name, count in report[key]["motion_from"].items())
        for key in ("pipeline_odometry", "pipeline_image"))
    lines += ["", f"motion per frame from: {sources}",
              "live tracks: junction and slot tracks held after the call (every state); motion: "
                  "TrackingPipeline's own timing of the ego-motion estimate, tracking: of the association, "
                  "fusion and track upkeep"]
    return "\n".join(lines)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _batch_sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"comma-separated batch sizes expected, got '{text}'") from exc
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"batch sizes must be at least 1, got '{text}'")
    return sizes


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    which = parser.add_argument_group("model (default: the shipped one)")
    which.add_argument("--model", help="checkpoint to benchmark")
    which.add_argument("--config", help="training config whose 'model' section gives the architecture (random weights)")
    which.add_argument("--backbone", help="backbone name for a random-weight model (resnet18/34/50, light)")
    which.add_argument("--input-size", type=_positive, help="input size in pixels for --backbone")
    parser.add_argument("--backend", choices=BACKENDS, default="auto",
                        help="inference backend (default auto: as the node's, ONNX Runtime on the CPU when installed)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32",
                        help="torch autocast precision (bf16 needs AVX512-BF16/AMX on the CPU; fp16 CUDA only)")
    parser.add_argument("--no-fuse-bn", action="store_true", help="keep batch norms separate (torch backend)")
    parser.add_argument("--no-channels-last", action="store_true", help="keep NCHW activations (torch backend)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda[:N] or auto (default cpu)")
    parser.add_argument("--threads", type=_positive, help="torch intra-op threads (default: torch's, one per core)")
    parser.add_argument("--runs", type=_positive, default=100, help="timed runs per stage (default 100)")
    parser.add_argument("--warmup", type=int, default=10, help="untimed runs first (default 10)")
    parser.add_argument("--batch-sizes", type=_batch_sizes, default=[1, 2, 4, 8],
                        help="replay batch sizes to try, comma-separated (default 1,2,4,8)")
    parser.add_argument("--encoding", choices=SUPPORTED_ENCODINGS, default="bgr8",
                        help="sensor_msgs/Image encoding the frames arrive in (default bgr8)")
    parser.add_argument("--image", help="BGR image file to detect on, or with --image-motion the view the 600 x 600 "
                                        "timing moves (default: a synthetic 600 x 600 scene)")
    parser.add_argument("--ablation", action="store_true", help="time each torch backend option and onnxruntime")
    parser.add_argument("--node", action="store_true",
                        help="also measure end to end through the real labcl_node process over DDS on this host")
    parser.add_argument("--fastdds-profile", type=Path, default=large_shm_profile(),
                        help="Fast DDS profile of both processes with --node (default: config/fastdds_large_shm.xml, "
                             "as the launch file runs the node); 'none' for Fast DDS's defaults")
    parser.add_argument("--node-tracking", choices=NODE_TRACKING, default="both",
                        help="run the node with tracking on, off, or both, one after the other (default both)")
    parser.add_argument("--node-rate", type=float, default=30.0,
                        help="frame rate of the open-loop part of --node (default 30 Hz, the issue's target)")
    parser.add_argument("--train", action="store_true",
                        help="instead: the training step, fast path (amp) against fp32, with both loss curves")
    parser.add_argument("--train-config", default=DEFAULT_TRAIN_CONFIG,
                        help=f"training config for --train (default {DEFAULT_TRAIN_CONFIG}; its batch and views)")
    parser.add_argument("--train-steps", type=_positive, default=20,
                        help="timed steps per path for --train (default 20, after --warmup of at most 3)")
    motion = parser.add_argument_group("image ego-motion (--image-motion)")
    motion.add_argument("--image-motion", action="store_true",
                        help="instead: compare the image ego-motion methods on consecutive PSDet strips")
    motion.add_argument("--psdet", type=Path, help="the PSDet folder (e.g. ../shared/psdet), for --image-motion")
    motion.add_argument("--drives", nargs="+",
                        help="drives to measure, as category/drive (default: the validation drives of the "
                             "training split)")
    motion.add_argument("--max-pairs", type=_positive,
                        help="at most this many consecutive pairs from each drive's start")
    tracker = parser.add_argument_group("the tracker alone (--tracking)")
    tracker.add_argument("--tracking", action="store_true",
                         help="instead: time the tracker on a synthetic drive's detections (no detector)")
    tracker.add_argument("--tracking-frames", type=_positive, default=TrackingBenchOptions.frames,
                         help=f"frames of the drive (default {TrackingBenchOptions.frames}; the image motion part "
                              f"renders at most {MAX_NODE_FRAMES})")
    parser.add_argument("--json", help="write the figures to this JSON file")
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format=f"{PROG}: %(message)s")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.model and (args.config or args.backbone or args.input_size):
        parser.error("--model excludes --config, --backbone and --input-size")
    if args.config and (args.backbone or args.input_size):
        parser.error("--config excludes --backbone and --input-size")
    if args.warmup < 0:
        parser.error("--warmup must be 0 or more")
    if args.image_motion != (args.psdet is not None):
        parser.error("--image-motion and --psdet go together")
    if args.backend == "onnx" and (args.precision != "fp32" or args.no_fuse_bn or args.no_channels_last):
        parser.error("--precision, --no-fuse-bn and --no-channels-last apply to the torch backend only")
    try:
        if args.image_motion:
            report = run_image_motion_bench(args.psdet, args.drives, args.max_pairs, image=args.image)
            formatter = format_image_motion
        elif args.train:
            report = run_training_bench(Path(args.train_config), args.train_steps, min(args.warmup, 3), args.threads)
            formatter = format_train
        elif args.tracking:
            report = run_tracking_bench(tracking_options(args))
            formatter = format_tracking
        else:
            report = run_inference_bench(inference_options(args))
            formatter = format_report
    except (BenchError, NodeLatencyError, ImageMotionBenchError, TrackingBenchError, ConfigError, CheckpointError,
            DeviceError, BackendUnavailableError, ValueError, FileNotFoundError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    report["command"] = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    print(formatter(report))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
        except OSError as exc:
            print(f"{PROG}: error: cannot write {args.json} ({exc.strerror or exc})", file=sys.stderr)
            return 2
    return 0


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")


if __name__ == "__main__":
    sys.exit(main())
