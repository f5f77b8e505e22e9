"""`labcl_eval`: score parking-slot detections with the PS2.0 protocol of DMPR-PS and LaB-CL.

Five modes (the two that detect can also compare with a baseline model):
  labcl_eval --data DIR --checkpoint PATH --out DIR   detect with the `Detector`, then score
  labcl_eval --gt DIR --pred DIR [--out DIR]          score prediction files of any detector
  labcl_eval --psdet DIR --checkpoint PATH [--out DIR]  detect on PSDet strips, score positions only
  labcl_eval --bag BAG [--odom-topic T] [--out DIR]   detect and track a bag's frames: raw against tracked
  labcl_eval --pseudo-directions --data DIR | --psdet DIR  check the paint-read direction pseudo-labels

Detections are decoded down to a low score (--sweep-floor) so the precision-recall curve can
sweep the threshold; precision and recall are reported at the operating threshold: --threshold,
else the --params file's decode.score_threshold, else, when detecting, the detector config's
(the node's default) and, with --gt/--pred, 0: foreign predictions are all scored, since their
scores need not live on this model's scale. Every mode prints the threshold it used.
Predictions are written as raw DMPR label JSON with a trailing score, so `--gt/--pred` on the
written folder reproduces the numbers. Bad or missing files are reported by name and skipped.

At and above the operating threshold the scored slots are exactly the node's: they are inferred
again from the junctions above it (a low-scoring junction between two ends would otherwise block
a slot that the node publishes). Below it, as in DMPR-PS, the curve sweeps the slots inferred
from all junctions above the floor by their own score (the smaller of their two junction scores).
Junction NMS commutes with the threshold, so the junctions at the operating point are the node's.

--psdet: each PSDet strip (labcl_ros.data.psdet) is placed in the 600 x 600 canvas beside the ego
car, detected there, its junctions mapped back to the strip and scored by position only
(labcl_ros.evaluation.positions: 10 px, one to one; the decoder's top and bottom band left out),
with a row per drive and an overall row.

--baseline PATH (or `shipped`) detects the same images with a second model and prints, per kind,
both operating points and the F1 difference with its interval from a paired bootstrap over the
images (labcl_ros.evaluation.compare), in blocks of --bootstrap-block consecutive images within
each drive or category: a difference whose interval holds zero is not shown by these images.

--track (with --psdet) and --bag run the node's tracker (labcl_ros.evaluation.tracking) over
consecutive frames and score the raw and the tracked output of every frame alike, with the
paired bootstrap of the F1 difference (tracked minus raw) in blocks of --bootstrap-block frames:
--psdet takes each drive's first --max-per-drive strips in order, by image motion (PSDet has no
odometry); --bag reads the bag's labelled frames and its odometry (--odom-topic, found when
there is one), and where the labels carry world IDs (labcl_synth --sequence) also scores the
tracks with py-motmetrics: MOTA, MOTP (px), IDF1, ID switches. The tracking.* settings are the
--params file's, as the node reads them. Single images (--data) are never tracked.

--pseudo-directions runs no model: it reads junction directions from the paint as training does
for PSDet strips (labcl_ros.data.pseudo_labels) and scores them against the labels of --data
(error per category), or counts how many --psdet junctions get one (per drive).

The runs live in labcl_ros.evaluation.runs and labcl_ros.evaluation.prediction_files; this
command maps its arguments to them, prints the report, writes summary.json and pr_curve.png, and
exits 2 with one message on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from labcl_ros.config import BACKENDS, ConfigError, DetectorConfig, from_dict, load_yaml
from labcl_ros.data.dataset import summarise_skipped
from labcl_ros.data.labels import write_json
from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES
from labcl_ros.evaluation.compare import (
    BootstrapConfig,
    Comparison,
    compare_kind,
    comparison_dict,
    format_comparisons,
    scored_images,
    scored_strips,
)
from labcl_ros.evaluation.errors import JunctionErrors, format_errors
from labcl_ros.evaluation.matching import EvalConfig
from labcl_ros.evaluation.metrics import ImageResult, summarise, summarise_by_category
from labcl_ros.evaluation.positions import (
    format_positions,
    position_summary_dict,
    summarise_positions,
    summarise_positions_by_group,
)
from labcl_ros.evaluation.prediction_files import score_prediction_files
from labcl_ros.evaluation.pseudo_labels import format_direction_scores
from labcl_ros.evaluation.report import (
    KINDS,
    format_categories,
    format_overall,
    format_sweep,
    pr_figure,
    summary_dict,
    sweep_row,
)
from labcl_ros.evaluation.runs import (
    DetectorOptions,
    EvalError,
    ModelUsed,
    ShippedModelError,
    detect_and_score,
    detect_and_score_strips,
    pseudo_direction_coverage,
    pseudo_directions_against_labels,
    sample_index,
    select_strips,
)
from labcl_ros.evaluation.tracking import MOT_METRICS, track_bag, track_strips
from labcl_ros.tracking.config import TrackingConfig

if TYPE_CHECKING:  # the ROS parameter table is imported only where a ROS params file is read
    from labcl_ros.ros.parameters import NodeSettings

PROG = "labcl_eval"
PSDET_BLOCK = 10  # consecutive frames: one bootstrap unit (for --psdet and --bag)


def _node_settings(path: str | Path, data: dict) -> NodeSettings | None:
    """The node's settings when `data` (read from `path`) is a ROS params file, else None."""
    if not any(isinstance(value, dict) and "ros__parameters" in value for value in data.values()):
        return None
    # Imported here so that a plain mapping needs no ROS message packages.
    from labcl_ros.ros.parameters import load_params_file

    return load_params_file(path)


def load_tracking_params(path: str | Path | None) -> TrackingConfig:
    """The tracking.* settings of the node's ROS params file; the defaults for none or a plain
    DetectorConfig mapping."""
    settings = _node_settings(path, load_yaml(path)) if path is not None else None
    return settings.tracking if settings is not None else TrackingConfig()


def load_detector_params(path: str | Path) -> DetectorConfig:
    """A DetectorConfig from the node's ROS params file (config/labcl.yaml: `labcl_node:` or `/**:`
    with `ros__parameters`, read exactly as the node and bag replay read it) or from a plain YAML
    mapping of DetectorConfig (`decode:`, `slots:`, `geometry:`)."""
    data = load_yaml(path)
    settings = _node_settings(path, data)
    if settings is not None:
        return settings.detector
    config = from_dict(DetectorConfig, data, str(path))
    try:
        config.validate()
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return config


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Score parking-slot detections with the PS2.0 protocol (DMPR-PS, LaB-CL): a junction\n"
                    "matches within 10 px at 600 px, 30 degrees and the same shape; a slot when both of its\n"
                    "ordered ends do. Prints precision and recall at the operating threshold, the 11-point AP,\n"
                    "why junctions were missed or false, and a per-category table; with --out writes\n"
                    "summary.json and pr_curve.png. --psdet scores\n"
                    "PSDet strips by junction position only, per drive. Every mode prints its threshold.",
        epilog="examples:\n"
               "  labcl_eval --data ps2.0 --checkpoint model.pt --out runs/eval\n"
               "  labcl_eval --gt ps2.0 --pred runs/eval/predictions --out runs/rescore\n"
               "  labcl_eval --psdet ../shared/psdet --checkpoint model.pt --max-per-drive 100\n"
               "  labcl_eval --data val --checkpoint model.pt --out runs/val --sweep 0.9 0.95 0.98 0.99\n"
               "  labcl_eval --psdet ../shared/psdet --checkpoint runs/x/best.pt --baseline shipped\n"
               "  labcl_eval --psdet ../shared/psdet --track --max-per-drive 150\n"
               "  labcl_eval --bag drive_bag --odom-topic /odom --out runs/tracked\n"
               "  labcl_eval --pseudo-directions --data data_synth_test",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    detect = parser.add_argument_group("detect and score")
    detect.add_argument("--data", type=Path, metavar="DIR",
                        help="dataset root (training/, testing/all/, testing/<category>/) "
                             "or a flat folder of images with labels beside them")
    detect.add_argument("--checkpoint", type=Path, default=None, metavar="PATH",
                        help="model checkpoint (default: the shipped model)")
    detect.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default: auto)")
    detect.add_argument("--backend", choices=BACKENDS, default="auto",
                        help="inference backend, as the node's parameter (default: auto, ONNX Runtime on the CPU)")
    detect.add_argument("--batch-size", type=int, default=8, metavar="N", help="images per forward pass (default: 8)")
    detect.add_argument("--max-images", type=int, default=None, metavar="N",
                        help="take only the first N labelled images (sorted by name)")
    score = parser.add_argument_group("score existing predictions")
    score.add_argument("--gt", type=Path, metavar="DIR", help="labels: a dataset root or a folder of label JSON files")
    score.add_argument("--pred", type=Path, metavar="DIR",
                       help="folder of prediction JSON files with the labels' stems")
    psdet = parser.add_argument_group("detect on PSDet strips and score positions only")
    psdet.add_argument("--psdet", type=Path, metavar="DIR",
                       help="PSDet root (<Category>/<drive>/ with <drive>_xml/ labels): detect with --checkpoint "
                            "and score junction positions within 10 px, per drive and overall")
    psdet.add_argument("--drives", nargs="+", default=None, metavar="DRIVE",
                       help="drives to score, as Category/drive, or 'all' "
                            f"(default: the validation drives {', '.join(DEFAULT_VAL_DRIVES)})")
    psdet.add_argument("--max-per-drive", type=int, default=None, metavar="N",
                       help="score N strips per drive, spread evenly over it (its frames are consecutive)")
    track = parser.add_argument_group("track consecutive frames: raw against tracked")
    track.add_argument("--track", action="store_true",
                       help="with --psdet: each drive's strips in order through the tracker (image motion)")
    track.add_argument("--bag", type=Path, metavar="BAG",
                       help="detect and track the frames of an image bag with its /labels (and odometry)")
    track.add_argument("--odom-topic", default=None, metavar="TOPIC",
                       help="with --bag: the nav_msgs/Odometry topic (default: the bag's only one, if any)")
    compare = parser.add_argument_group("compare with a baseline model (with --data or --psdet)")
    compare.add_argument("--baseline", default=None, metavar="PATH",
                         help="a second checkpoint, or 'shipped' for the shipped model: detect the same images "
                              "with it and print the F1 difference with a paired-bootstrap interval")
    compare.add_argument("--bootstrap-block", type=int, default=None, metavar="N",
                         help="images drawn together: N consecutive images by name within each drive or "
                              f"category (default: {PSDET_BLOCK} with --psdet, whose frames are consecutive video; "
                              "1 with --data)")
    compare.add_argument("--resamples", type=int, default=BootstrapConfig.resamples, metavar="N",
                         help=f"bootstrap draws (default: {BootstrapConfig.resamples})")
    pseudo = parser.add_argument_group("check the direction pseudo-labels (no model)")
    pseudo.add_argument("--pseudo-directions", action="store_true",
                        help="read directions from the paint as training does for PSDet strips: with --data score "
                             "them against the labels, with --psdet count how many junctions get one")
    common = parser.add_argument_group("common")
    common.add_argument("--split", default="testing", choices=["testing", "training"],
                        help="dataset split (default: testing)")
    common.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder: predictions/, summary.json, pr_curve.png "
                             "(required with --data; --psdet writes summary.json)")
    common.add_argument("--params", type=Path, default=None, metavar="YAML",
                        help="detector parameters: a ROS params file such as config/labcl.yaml or a plain "
                             "YAML mapping of decode/slots/geometry; its score threshold is the operating point")
    common.add_argument("--threshold", type=float, default=None, metavar="SCORE",
                        help="operating score threshold (default: the --params file's decode.score_threshold; "
                             "without one, the detector config's when detecting and 0, every prediction, "
                             "with --gt/--pred)")
    common.add_argument("--sweep", type=float, nargs="+", default=None, metavar="SCORE",
                        help="also print precision, recall and F1 at each of these thresholds, from the same "
                             "detections (to choose an operating threshold on a validation set)")
    common.add_argument("--sweep-floor", type=float, default=EvalConfig.sweep_floor, metavar="SCORE",
                        help=f"lowest score decoded for the PR curve (default: {EvalConfig.sweep_floor})")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    scoring = args.gt is not None or args.pred is not None
    if (args.data is not None) + scoring + (args.psdet is not None) + (args.bag is not None) != 1:
        parser.error("give one of --data (detect and score), --gt and --pred (score predictions), "
                     "--psdet (detect on PSDet strips) or --bag (detect and track a bag)")
    if args.track and args.psdet is None:
        parser.error("--track goes with --psdet (--bag always tracks; single images are never tracked)")
    if args.odom_topic is not None and args.bag is None:
        parser.error("--odom-topic goes with --bag")
    if (args.track or args.bag is not None) and (args.baseline is not None or args.pseudo_directions):
        parser.error("--track and --bag compare raw against tracked output; they take no --baseline "
                     "or --pseudo-directions")
    if args.bag is not None and args.max_images is not None:
        parser.error("--bag scores every labelled frame; it takes no --max-images")
    if scoring and (args.gt is None or args.pred is None):
        parser.error("--gt and --pred go together")
    if args.pseudo_directions and scoring:
        parser.error("--pseudo-directions goes with --data or --psdet")
    if args.data is not None and args.out is None and not args.pseudo_directions:
        parser.error("--data needs --out for the predictions and the summary")
    if args.batch_size < 1 or (args.max_images is not None and args.max_images < 1):
        parser.error("--batch-size and --max-images must be at least 1")
    if args.psdet is None and (args.drives is not None or args.max_per_drive is not None):
        parser.error("--drives and --max-per-drive go with --psdet")
    if args.psdet is not None and args.max_images is not None:
        parser.error("--psdet takes --max-per-drive, not --max-images")
    if args.max_per_drive is not None and args.max_per_drive < 1:
        parser.error("--max-per-drive must be at least 1")
    tracking = args.track or args.bag is not None
    if args.baseline is None and not tracking and (args.bootstrap_block is not None
                                                   or args.resamples != BootstrapConfig.resamples):
        parser.error("--bootstrap-block and --resamples go with --baseline, --track or --bag")
    if args.baseline is not None and (scoring or args.pseudo_directions):
        parser.error("--baseline goes with --data or --psdet (it detects with a second model)")
    if args.baseline == "shipped" and args.checkpoint is None:
        parser.error("--baseline shipped needs --checkpoint: the candidate is the shipped model already")
    try:
        if args.pseudo_directions:
            _check_pseudo_directions(args)
            return 0
        detector_config = load_detector_params(args.params) if args.params else DetectorConfig()
        threshold, source = operating_threshold(args, detector_config)
        if args.sweep is not None and not all(0.0 <= t <= 1.0 for t in args.sweep):
            parser.error("--sweep thresholds must be in [0, 1]")
        floor = min(args.sweep_floor, threshold, *(args.sweep or []))
        config = EvalConfig(score_threshold=threshold, sweep_floor=floor)
        config.validate()
        bootstrap = _bootstrap_config(args)
        print(f"operating threshold: score >= {threshold:g} ({source})")
        if tracking:
            _track_and_score(args, detector_config, load_tracking_params(args.params), config, source, bootstrap)
            return 0
        if args.psdet is not None:
            _psdet_detect_and_score(args, detector_config, config, source, bootstrap)
            return 0
        params = str(args.params) if args.params else None
        comparison = None
        if args.data is not None:
            index = sample_index(args.data, args.split, args.max_images)
            run = detect_and_score(index, _detector_options(args), detector_config, config, args.out / "predictions")
            results, skipped = run.results, run.skipped
            sources = {"mode": "detect", "checkpoint": str(run.model.checkpoint), "data": str(args.data),
                       "split": args.split, "params": params, "device": run.model.device,
                       "backend": run.model.backend}
            if bootstrap is not None:
                baseline = detect_and_score(index, _baseline_options(args), detector_config, config,
                                            args.out / "baseline" / "predictions")
                comparison = ComparisonReport.of(
                    [compare_kind(kind, scored_images(baseline.results, kind), scored_images(results, kind),
                                  threshold, bootstrap) for kind in KINDS], bootstrap, "category", baseline.model)
        else:
            results, skipped = score_prediction_files(args.gt, args.pred, args.split, config, args.max_images)
            sources = {"mode": "score", "gt": str(args.gt), "pred": str(args.pred), "split": args.split,
                       "params": params}
        sources["threshold_source"] = source
        _report(args, config, results, skipped, sources, comparison)
    except (EvalError, ConfigError, FileNotFoundError, OSError) as exc:
        hint = " (this is the shipped model; pass --checkpoint PATH)" if isinstance(exc, ShippedModelError) else ""
        print(f"{PROG}: error: {exc}{hint}", file=sys.stderr)
        return 2
    return 0


def operating_threshold(args: argparse.Namespace, detector_config: DetectorConfig) -> tuple[float, str]:
    """The score at which precision and recall are reported, and where it came from.

    Scoring foreign predictions (--gt/--pred) filters nothing unless told to: another detector's
    scores need not live on this model's scale, and this model's 0.98 would cut most of them."""
    if args.threshold is not None:
        return args.threshold, "--threshold"
    if args.params is not None:
        return detector_config.decode.score_threshold, f"decode.score_threshold of {args.params}"
    if args.gt is not None:
        return 0.0, "every prediction given: --gt/--pred without --threshold or --params"
    return detector_config.decode.score_threshold, "decode.score_threshold of the default detector config"


def _detector_options(args: argparse.Namespace) -> DetectorOptions:
    return DetectorOptions(checkpoint=args.checkpoint, device=args.device, backend=args.backend,
                           batch_size=args.batch_size)


def _baseline_options(args: argparse.Namespace) -> DetectorOptions:
    checkpoint = None if args.baseline == "shipped" else Path(args.baseline)
    return dataclasses.replace(_detector_options(args), checkpoint=checkpoint)


def _bootstrap_config(args: argparse.Namespace) -> BootstrapConfig | None:
    """None without --baseline, --track or --bag."""
    if args.baseline is None and not args.track and args.bag is None:
        return None
    block = args.bootstrap_block
    if block is None:
        block = PSDET_BLOCK if args.psdet is not None or args.bag is not None else 1
    config = BootstrapConfig(resamples=args.resamples, block=block)
    config.validate()
    return config


@dataclass
class ComparisonReport:
    """What --baseline adds: a printed table and summary.json's "comparison" entry."""

    text: str
    entry: dict  # the baseline's checkpoint and the comparison of each kind

    @classmethod
    def of(cls, comparisons: list[Comparison], bootstrap: BootstrapConfig, group_title: str,
           baseline: ModelUsed) -> ComparisonReport:
        return cls(format_comparisons(comparisons, bootstrap, group_title),
                   {"baseline": str(baseline.checkpoint),
                    "comparison": [comparison_dict(c, bootstrap) for c in comparisons]})


def _psdet_detect_and_score(args: argparse.Namespace, detector_config: DetectorConfig, config: EvalConfig,
                            threshold_source: str, bootstrap: BootstrapConfig | None) -> None:
    selection = select_strips(args.psdet, args.drives, args.max_per_drive)
    run = detect_and_score_strips(selection, _detector_options(args), detector_config, config)
    comparison = None
    if bootstrap is not None:
        baseline = detect_and_score_strips(selection, _baseline_options(args), detector_config, config)
        comparison = ComparisonReport.of(
            [compare_kind("positions", scored_strips(baseline.results), scored_strips(run.results),
                          config.score_threshold, bootstrap)], bootstrap, "drive", baseline.model)
    overall = summarise_positions(run.results, config.score_threshold)
    by_drive = summarise_positions_by_group(run.results, config.score_threshold)
    print(format_positions(overall, by_drive, run.position_config))
    print("directions of the matched junctions against the directions read from the paint (pseudo-labels, "
          "not labels; labelled: the share the paint gave one)")
    print(format_direction_scores(run.directions))
    sweep = [sweep_row(t, {"positions": summarise_positions(run.results, t).junctions.operating})
             for t in args.sweep or []]
    if sweep:
        print(format_sweep(sweep))
    if comparison is not None:
        print(comparison.text)
    _print_skipped(run.skipped, args.out)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        summary = {"mode": "psdet", "checkpoint": str(run.model.checkpoint), "psdet": str(args.psdet),
                   "drives": selection.drives, "max_per_drive": args.max_per_drive,
                   "params": str(args.params) if args.params else None,
                   "device": run.model.device, "backend": run.model.backend,
                   "threshold": config.score_threshold,
                   "threshold_source": threshold_source, "sweep_floor": config.sweep_floor,
                   **position_summary_dict(overall, by_drive, run.position_config),
                   "directions_against_pseudo_labels": [row.as_dict() for row in run.directions],
                   "sweep": sweep, "skipped": run.skipped,
                   **(comparison.entry if comparison is not None else {})}
        write_json(args.out / "summary.json", summary)
        print(f"wrote {args.out / 'summary.json'}")


def _track_and_score(args: argparse.Namespace, detector_config: DetectorConfig, tracking: TrackingConfig,
                     config: EvalConfig, threshold_source: str, bootstrap: BootstrapConfig) -> None:
    """Raw against tracked, frame by frame, on PSDet drives (--psdet --track) or a bag (--bag)."""
    if not tracking.enabled:
        raise EvalError("tracking.enabled is false in the params file: there is no tracked output to score")
    threshold = config.score_threshold
    if args.bag is not None:
        run = track_bag(args.bag, _detector_options(args), detector_config, tracking, config, args.odom_topic)
        comparisons = [compare_kind(kind, scored_images(run.raw, kind), scored_images(run.tracked, kind), threshold,
                                    bootstrap) for kind in KINDS]
        source = {"bag": str(args.bag), "odom_topic": args.odom_topic}
    else:
        selection = select_strips(args.psdet, args.drives)
        run = track_strips(selection, _detector_options(args), detector_config, tracking, config, args.max_per_drive)
        comparisons = [compare_kind("positions", scored_strips(run.raw), scored_strips(run.tracked), threshold,
                                    bootstrap)]
        source = {"psdet": str(args.psdet), "drives": selection.drives, "max_per_drive": args.max_per_drive}
    print(f"tracking: motion source {tracking.motion_source}, {run.resets} resets; ego-motion per frame: "
          + ", ".join(f"{name} {count}" for name, count in run.motion_sources.most_common()))
    print("raw (baseline) against tracked (candidate) output, frame by frame:")
    print(format_comparisons(comparisons, bootstrap, "drive"))
    for kind, values in run.mot.items():
        print(f"{kind} as tracks (py-motmetrics, {int(values['num_unique_objects'])} labelled objects over "
              f"{int(values['num_objects'])} frame appearances): MOTA {values['mota']:.4f}  MOTP "
              f"{values['motp']:.2f} px  IDF1 {values['idf1']:.4f}  ID switches {int(values['num_switches'])}  "
              f"false {int(values['num_false_positives'])}  missed {int(values['num_misses'])}")
    _print_skipped(run.skipped, args.out)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        summary = {"mode": "track", **source, "checkpoint": str(run.model.checkpoint),
                   "params": str(args.params) if args.params else None, "device": run.model.device,
                   "backend": run.model.backend, "threshold": threshold, "threshold_source": threshold_source,
                   "tracking": dataclasses.asdict(tracking), "resets": run.resets,
                   "motion_sources": dict(run.motion_sources),
                   "comparison": [comparison_dict(c, bootstrap) for c in comparisons],
                   "mot": {kind: {name: values[name] for name in MOT_METRICS} for kind, values in run.mot.items()},
                   "skipped": run.skipped}
        write_json(args.out / "summary.json", summary)
        print(f"wrote {args.out / 'summary.json'}")


def _check_pseudo_directions(args: argparse.Namespace) -> None:
    if args.data is not None:
        rows, skipped = pseudo_directions_against_labels(sample_index(args.data, args.split, args.max_images))
        title = f"direction pseudo-labels against the labels of {args.data} ({args.split})"
    else:
        rows, skipped = pseudo_direction_coverage(select_strips(args.psdet, args.drives, args.max_per_drive))
        title = f"direction pseudo-labels on the PSDet strips of {args.psdet} (no direction labels: coverage only)"
    print(title)
    print(format_direction_scores(rows))
    _print_skipped(skipped, args.out)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(args.out / "summary.json", {"mode": "pseudo_directions", "rows": [row.as_dict() for row in rows],
                                               "skipped": skipped})
        print(f"wrote {args.out / 'summary.json'}")


def _print_skipped(skipped: list[str], out: Path | None) -> None:
    """The skipped files, a folder's files of one reason on one line; summary.json lists each."""
    for line in summarise_skipped(skipped):
        print(f"skipped {line}")
    where = f" (each listed in {out / 'summary.json'})" if skipped and out is not None else ""
    print(f"skipped {len(skipped)} files{where}")


def _report(args: argparse.Namespace, config: EvalConfig, results: list[ImageResult], skipped: list[str],
            sources: dict, comparison: ComparisonReport | None = None) -> None:
    if not results:
        raise EvalError(f"no image could be scored ({len(skipped)} files skipped)")
    overall = summarise(results, config.score_threshold)
    by_category = summarise_by_category(results, config.score_threshold)
    print(format_overall(overall))
    errors = sum((image.junction_errors for image in results), JunctionErrors())
    print(format_errors(errors, config))
    table = format_categories(by_category)
    if table:
        print(table)
    sweep = []
    for t in args.sweep or []:
        at = summarise(results, t)
        sweep.append(sweep_row(t, {kind: getattr(at, kind).operating for kind in KINDS}))
    if sweep:
        print(format_sweep(sweep))
    if comparison is not None:
        print(comparison.text)
    _print_skipped(skipped, args.out)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(args.out / "summary.json",
                   {**summary_dict(overall, by_category, config, skipped, sources),
                    "junction_errors": dataclasses.asdict(errors), "sweep": sweep,
                    **(comparison.entry if comparison is not None else {})})
        pr_figure(overall).savefig(args.out / "pr_curve.png")
        print(f"wrote {args.out / 'summary.json'} and {args.out / 'pr_curve.png'}")


if __name__ == "__main__":
    raise SystemExit(main())
