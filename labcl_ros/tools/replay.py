"""`labcl_replay`: run the detector over an image bag offline, or make a bag from an image folder.

  labcl_replay IN_BAG --out OUT_BAG [--params config/labcl.yaml] [--debug-image] [--pred-dir DIR] ...
  labcl_replay --make-bag DIR_OF_IMAGES --out BAG [--rate HZ] [--compressed] [--ros1]
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from labcl_ros.bag.reader import BagError
from labcl_ros.bag.writer import STORAGES
from labcl_ros.config import ConfigError
from labcl_ros.detector import DeviceError
from labcl_ros.model.checkpoint import CheckpointError

PROG = "labcl_replay"
EPILOG = """\
examples:
  labcl_replay drive_bag --out drive_detections --params config/labcl.yaml --video drive.mp4
  labcl_replay --make-bag ps2.0/testing/all --out ps2_test --rate 10 --compressed
  labcl_replay ps2_test --out ps2_test_det --pred-dir pred --labels-dir gt && labcl_eval --gt gt --pred pred
  labcl_replay drive_bag --out drive_tracks --odom-topic /odom --track-pred-dir tracked --labels-dir gt

Tracking (the params file's tracking.*, on by default) runs the node's tracker over the frames in
order with the bag's nav_msgs/Odometry (--odom-topic, found when there is exactly one) and writes
/tracks/junctions, /tracks/parking_slots, /tracks/slot_poses and /tracks/slots; --track-pred-dir
writes the tracks inside each image as prediction files, read as --pred-dir's are.

Bags made with --make-bag carry a /labels topic with each image's file stem and DMPR label;
--pred-dir, --labels-dir and --frames-dir name their files after those stems (other bags: after
the header stamp, <sec>_<nanosec>), so `labcl_eval --gt --pred` pairs them.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.splitlines()[0].split(": ", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    parser.add_argument("in_bag", nargs="?", type=Path,
                        help="input bag: a ROS 2 bag folder (sqlite3 or mcap), an .mcap/.db3 file or a ROS 1 .bag")
    parser.add_argument("--out", type=Path, required=True, help="output bag (never overwritten)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="output storage (default mcap)")

    run = parser.add_argument_group("replay")
    run.add_argument("--topic", help="image topic (default: the bag's only Image or CompressedImage topic)")
    run.add_argument("--params", type=Path,
                     help="the node's params file, e.g. config/labcl.yaml: thresholds, geometry, frame_id, "
                     "model_path, device and publish_debug_image as the node reads them")
    run.add_argument("--model", type=Path, help="checkpoint (default: the params file's model_path, else the "
                     "shipped model)")
    run.add_argument("--device", help="cpu, cuda, cuda:N or auto (default: the params file's device, else cpu)")
    run.add_argument("--debug-image", action="store_true",
                     help="also write annotated images on /debug_image (or publish_debug_image in --params)")
    run.add_argument("--frames-dir", type=Path, help="write annotated PNG frames here")
    run.add_argument("--video", type=Path, help="write an MP4 (mp4v) of the annotated frames")
    run.add_argument("--pred-dir", type=Path, help="write DMPR predictions with scores here (for labcl_eval --pred)")
    run.add_argument("--labels-dir", type=Path, help="write the bag's own labels here (for labcl_eval --gt)")
    run.add_argument("--odom-topic", help="nav_msgs/Odometry topic for the tracker's ego-motion (default: the "
                     "bag's only one, if any)")
    run.add_argument("--track-pred-dir", type=Path, help="write the tracks inside each image as DMPR predictions "
                     "here (for labcl_eval --pred)")
    run.add_argument("--batch-size", type=int, default=8, help="frames per forward pass (default 8)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")

    make = parser.add_argument_group("make a bag from a folder of images (and their DMPR labels)")
    make.add_argument("--make-bag", type=Path, metavar="DIR", help="the folder of images")
    make.add_argument("--rate", type=float, default=10.0, help="frames per second of the stamps (default 10)")
    make.add_argument("--compressed", action="store_true",
                      help="sensor_msgs/CompressedImage on /image/compressed (JPEG/PNG files kept byte for byte)")
    make.add_argument("--ros1", action="store_true", help="write a ROS 1 bag (OUT must end in .bag)")
    make.add_argument("--frame-id", default="avm", help="header frame_id of the images (default avm)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"{PROG}: %(levelname)s: %(message)s")
    if (args.make_bag is None) == (args.in_bag is None):
        parser.error("give either IN_BAG (replay) or --make-bag DIR")
    try:
        return _make_bag(args) if args.make_bag is not None else _replay(args)
    except (BagError, ConfigError, CheckpointError, DeviceError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; no output bag was written", file=sys.stderr)
        return 130


class StopRequest:
    """SIGINT and SIGTERM handler that only records the request; replay polls it between frames.
    A second Ctrl-C stops at once."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum: int, frame: object) -> None:
        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal = signum

    def requested(self) -> bool:
        return self.signal is not None


def _make_bag(args: argparse.Namespace) -> int:
    from labcl_ros.bag.make_bag import make_bag

    storage = "ros1" if args.ros1 else args.storage
    if storage == "ros1" and args.out.suffix != ".bag":
        raise BagError(f"{args.out}: a ROS 1 bag's name must end in .bag")
    assert storage in STORAGES
    summary = make_bag(args.make_bag, args.out, storage, args.rate, args.compressed, args.frame_id)
    print(f"wrote {summary.frames} images ({summary.labelled} with labels) on {summary.topic} "
          f"at {args.rate:g} Hz into {summary.path}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    # Imported here so --help and --make-bag need neither torch nor rclpy.
    from labcl_ros.bag.replay import ReplayOptions, ReplayStoppedError, replay
    from labcl_ros.detector import default_model_path
    from labcl_ros.ros.parameters import NodeSettings, load_params_file

    # The node's own reading of its params file, so replay and node can never disagree.
    settings = load_params_file(args.params) if args.params is not None else NodeSettings(device="cpu")
    options = ReplayOptions(
        in_bag=args.in_bag, out_bag=args.out, topic=args.topic, storage=args.storage, config=settings.detector,
        tracking=settings.tracking, odom_topic=args.odom_topic, track_pred_dir=args.track_pred_dir,
        frame_id=settings.frame_id, model=args.model or (Path(settings.model_path) if settings.model_path else None),
        device=args.device or settings.device, backend=settings.backend,
        debug_image=args.debug_image or settings.publish_debug_image,
        frames_dir=args.frames_dir, video=args.video, pred_dir=args.pred_dir, labels_dir=args.labels_dir,
        batch_size=args.batch_size, progress=not args.no_progress)
    if options.model is None and not default_model_path().is_file():
        raise BagError(f"the shipped model {default_model_path()} is missing; pass --model PATH")
    stop = StopRequest()
    previous = {signum: signal.signal(signum, stop) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = replay(options, stop_requested=stop.requested)
    except ReplayStoppedError as exc:
        print(f"{PROG}: {signal.Signals(stop.signal).name} after {exc.frames} frames: interrupted; "
              "no output bag was written", file=sys.stderr)
        return 128 + stop.signal
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(summary.describe())
    if summary.frames == 0:
        print(f"{PROG}: error: no frame of {summary.topic} could be decoded", file=sys.stderr)
    return 1 if summary.broken or summary.frames == 0 else 0


if __name__ == "__main__":
    raise SystemExit(main())
