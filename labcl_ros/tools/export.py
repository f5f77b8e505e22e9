"""`labcl_export CHECKPOINT --out model.onnx [--batch dynamic|N]`: the inference network as ONNX.

The graph is `InferenceNet`: uint8 RGB NCHW `images` (N x 3 x S x S, S the model's input size)
in, the packed float32 `prediction` map (N x 6 x G x G: junction probability, L probability,
x, y offsets in the cell, cos, sin) out, exactly what `Detector.forward` returns. The file is
validated with the ONNX checker, carries the model config and the weights' SHA-256 in its
metadata, and, when onnxruntime is installed, is run once against torch on a random batch
(it must agree within labcl_ros.backends.ONNX_TOLERANCE).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from labcl_ros.backends import (
    ONNX_OPSET,
    ONNX_TOLERANCE,
    BackendUnavailableError,
    OnnxBackend,
    export_onnx,
    max_difference_from_torch,
)
from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint
from labcl_ros.model.network import InferenceNet

PROG = "labcl_export"
VERIFY_BATCH = 2


class ExportError(RuntimeError):
    """A problem with the command's input that ends the run with one message."""


def _batch(text: str) -> int | None:
    """None for a dynamic batch dimension, else the fixed batch size."""
    if text == "dynamic":
        return None
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"'dynamic' or a positive batch size expected, got '{text}'") from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f"batch size must be at least 1, got {value}")
    return value


def export(checkpoint_path: Path, out: Path, batch: int | None, verify: bool) -> str:
    checkpoint = load_checkpoint(checkpoint_path)
    config = checkpoint.model.config
    network = InferenceNet(checkpoint.model).eval()
    metadata = {
        "labcl_ros.model_config": json.dumps(dataclasses.asdict(config)),
        "labcl_ros.weights_sha256": str(checkpoint.metadata.get("sha256", "")),
        "labcl_ros.source": checkpoint_path.name,
    }
    model = export_onnx(network, config.input_size, dynamic_batch=batch is None, batch_size=batch or 1,
                        metadata=metadata)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    try:
        tmp.write_bytes(model)
        tmp.replace(out)
    except OSError as exc:
        raise ExportError(f"cannot write {out} ({exc.strerror or exc})") from exc
    shape = f"{'N' if batch is None else batch} x 3 x {config.input_size} x {config.input_size} uint8"
    lines = [f"wrote {out} ({len(model) / 1e6:.1f} MB, opset {ONNX_OPSET}, checked): images {shape} -> "
             f"prediction {'N' if batch is None else batch} x 6 x {config.grid_size} x {config.grid_size} float32"]
    if verify:
        try:
            difference = max_difference_from_torch(OnnxBackend(model, torch.device("cpu")), network,
                                                   config.input_size, batch or VERIFY_BATCH)
        except BackendUnavailableError as exc:
            lines.append(f"not compared with torch: {exc}")
        else:
            if difference > ONNX_TOLERANCE:
                raise ExportError(f"ONNX Runtime differs from torch by {difference:.2e} (> {ONNX_TOLERANCE:.0e}); "
                                  f"{out} was written but should not be used")
            lines.append(f"ONNX Runtime matches torch: max |difference| {difference:.2e} <= {ONNX_TOLERANCE:.0e}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="labcl_ros checkpoint (.pt)")
    parser.add_argument("--out", required=True, help="ONNX file to write")
    parser.add_argument("--batch", type=_batch, default=1,
                        help="'dynamic' for any batch size, or a fixed batch size (default 1)")
    parser.add_argument("--no-verify", action="store_true", help="skip the comparison with torch")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        print(export(Path(args.checkpoint), Path(args.out), args.batch, verify=not args.no_verify))
    except (CheckpointError, ExportError, BackendUnavailableError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
