"""The PS2.0 evaluation protocol (DMPR-PS, LaB-CL): matching, precision, recall, 11-point AP; and
position-only junction scoring for labels without shape or direction (PSDet). The runs over a
dataset behind `labcl_eval` are in `runs` (detect and score) and `prediction_files` (score another
detector's files), and the paired comparison of two models in `compare`, imported from there."""

from labcl_ros.evaluation.matching import EvalConfig, MatchResult, match_junctions, match_slots, slot_ends
from labcl_ros.evaluation.metrics import (
    ImageResult,
    Summary,
    average_precision,
    evaluate_image,
    operating_point,
    pr_curve,
    summarise,
    summarise_by_category,
)
from labcl_ros.evaluation.positions import (
    PositionConfig,
    PositionResult,
    PositionSummary,
    format_positions,
    in_band,
    match_positions,
    position_summary_dict,
    summarise_positions,
    summarise_positions_by_group,
)

__all__ = [
    "EvalConfig",
    "ImageResult",
    "MatchResult",
    "PositionConfig",
    "PositionResult",
    "PositionSummary",
    "Summary",
    "average_precision",
    "evaluate_image",
    "format_positions",
    "in_band",
    "match_junctions",
    "match_positions",
    "match_slots",
    "operating_point",
    "position_summary_dict",
    "pr_curve",
    "slot_ends",
    "summarise",
    "summarise_by_category",
    "summarise_positions",
    "summarise_positions_by_group",
]
