"""Stress the real `labcl_node` process over DDS: overload, soak and fuzzing.

  python -m labcl_ros.tools.stress overload [--rate 100] [--duration 60]
  python -m labcl_ros.tools.stress soak [--frames 10000] [--rate 30]
  python -m labcl_ros.tools.stress fuzz [--cases 3000] [--transport raw|compressed|both]
  python -m labcl_ros.tools.stress publish --namespace NS [--rate 30]   (only a stand-in camera)

Each mode starts the node as its own process (the colcon-installed executable with `--node-command`,
or `python -m labcl_ros.tools.node`), publishes images to it from this process, listens to
its `junctions` and `/diagnostics`, samples its resident memory from /proc, and prints a summary
(with `--json`, also writes it). Latency is measured from publishing a frame to receiving the
junctions stamped with that frame's stamp. The runs are `labcl_ros.harness.stress`; the tests in
test/hardening run shortened forms.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from labcl_ros.harness.node_process import default_node_command
from labcl_ros.harness.stress import RunOptions, StressError, fuzz, publish_forever, stream
from labcl_ros.ros.fastdds import large_shm_profile, use_fastdds_profile

PROG = "python -m labcl_ros.tools.stress"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Set ROS_DOMAIN_ID to keep the run away from other ROS graphs.")
    sub = parser.add_subparsers(dest="mode", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--model", help="checkpoint for the node (default: the node's shipped model)")
    common.add_argument("--size", type=int, default=600, help="square frame size in pixels (default 600)")
    common.add_argument("--compressed", action="store_true", help="publish sensor_msgs/CompressedImage (JPEG)")
    common.add_argument("--best-effort", action="store_true", help="publish best effort instead of reliable")
    common.add_argument("--depth", type=int, default=1, help="history depth of the image publisher (default 1)")
    common.add_argument("--device", default="cpu", help="the node's device parameter (default cpu)")
    common.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="extra node parameter, repeatable")
    common.add_argument("--node-command", help="command that starts the node, e.g. the colcon-installed "
                                               "lib/labcl_ros/labcl_node (default: this Python)")
    common.add_argument("--json", type=Path, help="also write the summary as JSON to this file")
    common.add_argument("--log-dir", type=Path, help="keep the node's log here")
    common.add_argument("--warmup", type=float, default=2.0, help="seconds of frames before measuring (default 2)")
    common.add_argument("--fastdds-profile", type=Path, default=large_shm_profile(),
                        help="Fast DDS profile of this (publishing) process, as a camera driver should use for "
                             "large frames (default: config/fastdds_large_shm.xml); 'none' for Fast DDS defaults")
    overload = sub.add_parser("overload", parents=[common], help="frames faster than the model: 100 Hz for a minute")
    overload.add_argument("--rate", type=float, default=100.0)
    overload.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    soak = sub.add_parser("soak", parents=[common], help="many frames at camera rate: 10,000 at 30 Hz")
    soak.add_argument("--rate", type=float, default=30.0)
    soak.add_argument("--frames", type=int, default=10_000)
    fuzz_parser = sub.add_parser("fuzz", parents=[common], help="malformed Image / CompressedImage messages")
    fuzz_parser.add_argument("--cases", type=int, default=3000, help="malformed messages per transport")
    fuzz_parser.add_argument("--rate", type=float, default=500.0, help="malformed messages per second")
    fuzz_parser.add_argument("--transport", choices=["raw", "compressed", "both"], default="both")
    fuzz_parser.add_argument("--seed", type=int, default=0)
    publish = sub.add_parser("publish", help="only play synthetic frames into NAMESPACE/image (a stand-in camera)")
    publish.add_argument("--namespace", required=True, help="the node's namespace, e.g. /car")
    publish.add_argument("--size", type=int, default=600)
    publish.add_argument("--rate", type=float, default=30.0)
    publish.add_argument("--frames", type=int, help="stop after this many (default: until Ctrl-C)")
    publish.add_argument("--compressed", action="store_true")
    publish.add_argument("--best-effort", action="store_true")
    return parser


def _parameters(items: Sequence[str]) -> dict[str, object]:
    parameters: dict[str, object] = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise StressError(f"--param '{item}' must look like NAME:=VALUE")
        parameters[name] = value
    return parameters


def run(args: argparse.Namespace) -> dict:
    if args.mode == "publish":
        sent = publish_forever(args.namespace, args.size, args.rate, args.compressed, not args.best_effort,
                               args.frames)
        print(f"published {sent} frames", flush=True)
        return {}
    command = shlex.split(args.node_command) if args.node_command else default_node_command()
    options = RunOptions(command=command, model=args.model, size=args.size, compressed=args.compressed,
                         reliable=not args.best_effort, device=args.device,
                         extra_parameters=_parameters(args.param), warmup_s=args.warmup, log_dir=args.log_dir,
                         depth=args.depth)
    if args.mode == "overload":
        return {"mode": "overload", **stream(options, args.rate, count=None, duration=args.duration)}
    if args.mode == "soak":
        return {"mode": "soak", **stream(options, args.rate, count=args.frames, duration=None)}
    results = {}
    for transport in (["raw", "compressed"] if args.transport == "both" else [args.transport]):
        options.compressed = transport == "compressed"
        results[transport] = fuzz(options, args.cases, args.rate, seed=args.seed)
    return {"mode": "fuzz", **results}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        use_fastdds_profile(getattr(args, "fastdds_profile", None))
        summary = run(args)
    except (StressError, FileNotFoundError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    if not summary:
        return 0
    text = json.dumps(summary, indent=2, default=str)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

