"""What the node adds to `Detector.detect`: decoding the image message, building and publishing
PointCloud2 and MarkerArray (and the debug image), and the hand-over to the worker thread.

  python -m labcl_ros.tools.latency [--model PATH] [--frames 100] [--size 600] [--debug-image]

Runs a `LabclNode` in this process under the namespace /labcl_latency (so no live node is fed)
and a camera stand-in that publishes bgr8 frames over DDS, one at a time, each when the previous
one was answered (`labcl_ros.harness.latency`). Per frame it takes the node's own timings
(callback to last publish, and detect alone) and the camera's (publish to slots received), and
reports median and 95th percentile of each minus detect, plus the conversion alone without DDS.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from labcl_ros.config import ConfigError
from labcl_ros.detector import DeviceError, default_model_path
from labcl_ros.harness.latency import format_report, measure_added_latency
from labcl_ros.model.checkpoint import CheckpointError
from labcl_ros.ros.diagnostics import LATENCY_WINDOW

PROG = "python -m labcl_ros.tools.latency"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    parser.add_argument("--model", type=Path, help="checkpoint (default: the shipped model)")
    parser.add_argument("--frames", type=int, default=100, help=f"measured frames (at most {LATENCY_WINDOW - 10})")
    parser.add_argument("--size", type=int, default=600, help="square input size in pixels (default 600)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    parser.add_argument("--debug-image", action="store_true", help="also draw and publish the debug image")
    parser.add_argument("--score-threshold", type=float, help="decode.score_threshold (default the node's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    model = args.model or default_model_path()
    try:
        report = measure_added_latency(model, args.frames, size=args.size, device=args.device,
                                       debug=args.debug_image, score_threshold=args.score_threshold)
    except (CheckpointError, ConfigError, DeviceError, ValueError, RuntimeError) as exc:
        print(f"latency: error: {exc}", file=sys.stderr)
        return 1
    print(format_report(report, str(model)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
