"""`labcl_synth`: synthetic PS2.0-like around-view parking scenes in PS2.0's own layout.

  labcl_synth --out DIR --count N --seed S [--test-fraction F] [--workers K] [--near-car F]
                                                                              write a dataset
  labcl_synth --stats DIR [--split training|testing]                          label statistics vs PS2.0
  labcl_synth --sheet FILE.jpg --seed S [--count N]                           a contact sheet of images 0..N-1
  labcl_synth --sequence OUT_BAG --frames N --seed S [--odom-noise F] [--rate HZ] [--odom-rate HZ]
              [--speed M_S] [--turn auto|none|left|right] [--storage mcap|sqlite3]
                                                                              a drive along rows of slots as a bag

The dataset holds `training/*.jpg|json` and `testing/all/*.jpg|json` (600 x 600 JPEG, raw DMPR
label JSON), so every loader of the project reads it like PS2.0. Image i depends only on
(seed, i): the same seed gives the same files, whatever the count or the number of workers.
`--near-car F` makes that share of the scenes run their slot rows along the ego car's very side,
junctions touching it, as real images show them (the default 0 gives the scenes of before).

`--sequence` renders a car driving along the rows of slots of a world larger than one view
(docs/synthetic_drives.md): /image at --rate, /labels with each mark's and slot's world ID,
/odom at --odom-rate with --odom-noise (0.02: about 2 % of the distance) and the true pose on
/ground_truth/odom at every image's stamp. The same arguments write the same bag.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from labcl_ros.data.labels import LabelError

PROG = "labcl_synth"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", type=Path, help="dataset folder to write (created if missing)")
    mode.add_argument("--stats", type=Path, metavar="DIR", help="print label statistics of DIR beside PS2.0's")
    mode.add_argument("--sheet", type=Path, metavar="FILE", help="write a JPEG contact sheet of the first --count "
                      "images of --seed (default 12), 4 per row at 300 px")
    mode.add_argument("--sequence", type=Path, metavar="OUT_BAG", help="write a synthetic drive of --frames "
                      "images as a bag (refused if OUT_BAG exists)")
    parser.add_argument("--count", type=int, help="number of images to write (with --out) or to show (--sheet)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--test-fraction", type=float, default=0.0,
                        help="share of images written to testing/all instead of training (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    parser.add_argument("--near-car", type=float, default=0.0, metavar="F",
                        help="share of scenes whose slot rows run along the ego car's side (default 0)")
    parser.add_argument("--split", choices=("training", "testing"), default="training",
                        help="split to summarise with --stats (default training)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    drive = parser.add_argument_group("a drive (--sequence)")
    drive.add_argument("--frames", type=int, help="number of images")
    drive.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="images per second (default 10)")
    drive.add_argument("--odom-rate", type=float, default=50.0, metavar="HZ",
                       help="odometry messages per second (default 50)")
    drive.add_argument("--odom-noise", type=float, default=0.0, metavar="F",
                       help="odometry error as a share of the distance travelled, e.g. 0.02 (default 0)")
    drive.add_argument("--speed", type=float, default=3.0, metavar="M_S", help="mean speed in m/s (default 3)")
    drive.add_argument("--turn", choices=("auto", "none", "left", "right"), default="auto",
                       help="a 90 degree turn into a second aisle (default auto: the seed decides on drives of "
                       "50 to 200 m)")
    drive.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (default mcap)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.stats is not None:
        return _stats(args.stats, args.split)
    if args.sheet is not None:
        return _sheet(args.sheet, args.seed, 12 if args.count is None else args.count)
    if args.sequence is not None:
        return _sequence(args)
    if args.count is None or args.count < 1:
        print(f"{PROG}: error: --out needs --count N with N >= 1", file=sys.stderr)
        return 2
    for option, share in (("--test-fraction", args.test_fraction), ("--near-car", args.near_car)):
        if not 0.0 <= share <= 1.0:
            print(f"{PROG}: error: {option} must be between 0 and 1, got {share}", file=sys.stderr)
            return 2
    if args.workers < 1:
        print(f"{PROG}: error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.out.exists() and not args.out.is_dir():
        print(f"{PROG}: error: {args.out} exists and is not a folder", file=sys.stderr)
        return 2
    from labcl_ros.data.synth import generate_dataset

    try:
        summary = generate_dataset(args.out, args.count, args.seed, args.test_fraction,
                                   progress=not args.no_progress, workers=args.workers, near_car=args.near_car)
    except OSError as exc:
        print(f"{PROG}: error: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"wrote {summary.training} training and {summary.testing} testing images "
          f"({summary.junctions} junctions, {summary.slots} slots) to {summary.out_dir}")
    return 0


def _sheet(path: Path, seed: int, count: int) -> int:
    if count < 1:
        print(f"{PROG}: error: --count must be >= 1, got {count}", file=sys.stderr)
        return 2
    import cv2

    from labcl_ros.data.synth.generate import contact_sheet

    ok, encoded = cv2.imencode(".jpg", contact_sheet(seed, count), [cv2.IMWRITE_JPEG_QUALITY, 80])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(encoded.tobytes())
    except OSError as exc:
        print(f"{PROG}: error: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"wrote a contact sheet of {count} images (seed {seed}) to {path} ({path.stat().st_size // 1024} KB)")
    return 0


def _sequence(args: argparse.Namespace) -> int:
    from labcl_ros.bag.drive_bag import DriveBagConfig, write_drive_bag
    from labcl_ros.bag.reader import BagError
    from labcl_ros.data.synth.drive import DriveConfig

    if args.frames is None:
        print(f"{PROG}: error: --sequence needs --frames N with N >= 1", file=sys.stderr)
        return 2
    try:
        drive = DriveConfig(frames=args.frames, seed=args.seed, rate_hz=args.rate, speed=args.speed, turn=args.turn)
        config = DriveBagConfig(odom_rate_hz=args.odom_rate, odom_noise=args.odom_noise, storage=args.storage)
    except ValueError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if args.sequence.exists() or args.sequence.is_symlink():
        print(f"{PROG}: error: {args.sequence} already exists; refusing to overwrite it", file=sys.stderr)
        return 2
    try:
        summary = write_drive_bag(args.sequence, drive, config)
    except ValueError as exc:  # a world too large for one canvas
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except (BagError, OSError) as exc:
        print(f"{PROG}: error: cannot write {args.sequence}: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {summary.frames} frames and {summary.odometry} odometry messages to {summary.path}: "
          f"{summary.metres:.1f} m driven past {summary.seen_junctions} of the world's {summary.world_junctions} "
          f"junctions and {summary.seen_slots} of its {summary.world_slots} slots (odometry noise "
          f"{args.odom_noise:g})")
    return 0


def _stats(root: Path, split: str) -> int:
    from labcl_ros.data.synth.stats import collect_stats, format_stats

    try:
        stats = collect_stats(root, split)
    except (FileNotFoundError, LabelError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    if stats.images == 0:
        print(f"{PROG}: error: no labelled images in the {split} split of {root}", file=sys.stderr)
        return 1
    print(format_stats(stats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
