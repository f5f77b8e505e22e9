"""`make demo`: synthetic scenes -> a bag -> the real labcl_node over DDS -> a bag of its outputs, scored.

  python -m labcl_ros.tools.demo [--frames 30] [--rate 5] [--out demo_output] [--model PATH]

Generates a short labelled synthetic scene set (fixed seed), writes it into a bag, starts the
`labcl_node` process with the shipped model and the node's params file, plays the bag's images
into it over DDS at the recorded rate (raw bgr8 frames of 1 MB, with the Fast DDS large
shared-memory profile as the launch file uses it), records the node's junctions and slots into a
bag with rosbags, and prints one line per frame and a summary scored with the PS2.0 protocol.
Everything stays in the output folder: scenes/, input_bag/, output_bag/, frames/ (the node's
annotated debug images) and node.log. The demo runs in its own DDS domain unless ROS_DOMAIN_ID is set.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

import numpy as np

from labcl_ros.harness.demo import DemoError, DemoRun, FrameScore, run_demo
from labcl_ros.harness.node_process import NodeExitedError

PROG = "labcl_demo"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0].split(": ", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    parser.add_argument("--frames", type=int, default=30, help="synthetic frames to play (default 30)")
    parser.add_argument("--rate", type=float, default=5.0, help="recorded and played frame rate in Hz (default 5)")
    parser.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output)")
    parser.add_argument("--model", type=Path, help="checkpoint (default: the shipped model)")
    return parser


class Terminated(BaseException):
    """SIGTERM: unwinds like Ctrl-C, so the node is stopped too (not a KeyboardInterrupt, which
    CPython may turn into a SIGINT exit status)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        if args.frames < 1 or not args.rate > 0:
            raise DemoError("--frames must be at least 1 and --rate positive")
        return demo(args.frames, args.rate, args.out, args.model)
    except (DemoError, NodeExitedError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Terminated) as exc:
        print(f"{PROG}: interrupted; the node was stopped", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    finally:
        signal.signal(signal.SIGTERM, previous)


def demo(frames: int, rate: float, out: Path, model: Path | None) -> int:
    """The demo, its progress and summary printed; 0 if the node stopped cleanly."""
    run = run_demo(frames, rate, out, model, say=lambda text: print(f"{PROG}: {text}", flush=True),
                   on_frame=_print_frame)
    print(f"{PROG}: labcl_node stopped (exit code {run.node_exit_code})")
    _summarise(run, rate, out)
    return 0 if run.node_exit_code == 0 else 1


def _print_frame(k: int, total: int, stem: str | None, score: FrameScore | None) -> None:
    if score is None:
        print(f"frame {k + 1:3d}/{total}  {stem}: no answer (the node keeps only the newest frame while busy)",
              flush=True)
        return
    slots_found = int(np.count_nonzero(score.slot_matches.true_positive))
    junctions_found = int(np.count_nonzero(score.junction_matches.true_positive))
    print(f"frame {k + 1:3d}/{total}  {stem}: junctions {score.junctions:2d} "
          f"({junctions_found}/{score.junction_matches.num_labels} labelled found)  slots {score.slots:2d} "
          f"({slots_found}/{score.slot_matches.num_labels} labelled found)  latency {score.latency_s * 1e3:6.1f} ms",
          flush=True)


def _summarise(run: DemoRun, rate: float, out: Path) -> None:
    played, answered = len(run.scores), len(run.answered)
    print(f"\n{PROG}: {played} frames played at {rate:g} Hz, {answered} answered, "
          f"{played - answered} without an answer")
    for kind in ("slots", "junctions") if answered else ():
        pooled = run.pooled(kind)
        labelled = pooled.true_positives + pooled.false_negatives
        print(f"  {kind:9s} {pooled.true_positives} of {labelled} labelled found, "
              f"{pooled.true_positives + pooled.false_positives} predicted: precision {_ratio(pooled.precision)}, "
              f"recall {_ratio(pooled.recall)} (PS2.0 protocol, answered frames)")
    latencies = run.latencies_ms()
    if len(latencies):
        print(f"  latency   publish -> slots received: median {np.median(latencies):.1f} ms, "
              f"p95 {np.percentile(latencies, 95):.1f} ms")
    print(f"  outputs   {out / 'output_bag'} (/junctions, /slots), {out / 'frames'} "
          f"({len(list((out / 'frames').glob('*.png')))} annotated frames), {out / 'node.log'}")


def _ratio(value: float | None) -> str:
    return "n/a" if value is None or math.isnan(value) else f"{value:.3f}"


if __name__ == "__main__":
    raise SystemExit(main())
