"""The PS2.0 evaluation protocol (DMPR-PS, LaB-CL): matching, precision, recall, 11-point AP."""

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

__all__ = [
    "EvalConfig",
    "ImageResult",
    "MatchResult",
    "Summary",
    "average_precision",
    "evaluate_image",
    "match_junctions",
    "match_slots",
    "operating_point",
    "pr_curve",
    "slot_ends",
    "summarise",
    "summarise_by_category",
]
