"""From the packed G x G prediction map to junctions (DMPR-PS `get_predicted_points`), vectorised."""

from __future__ import annotations

import numpy as np

from labcl_ros.config import DecodeConfig
from labcl_ros.model.network import PRED_COS, PRED_SCORE, PRED_SHAPE, PRED_SIN, PRED_X, PRED_Y
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions


def inside_boundary(x: np.ndarray, y: np.ndarray, boundary: float) -> np.ndarray:
    """Which normalised points lie where the decoder reports junctions: `boundary` or more from
    every edge (inclusive)."""
    lo, hi = boundary, 1.0 - boundary
    return (x >= lo) & (x <= hi) & (y >= lo) & (y <= hi)


def decode_junctions(prediction: np.ndarray, config: DecodeConfig) -> Junctions:
    """`prediction` is one (6, G, G) map from `LaBCLNet.predict`."""
    grid_h, grid_w = prediction.shape[1:]
    rows, cols = np.nonzero(prediction[PRED_SCORE] >= config.score_threshold)
    cells = prediction[:, rows, cols]
    x = (cols + cells[PRED_X]) / grid_w
    y = (rows + cells[PRED_Y]) / grid_h
    inside = inside_boundary(x, y, config.boundary)
    junctions = Junctions(
        x=x[inside],
        y=y[inside],
        direction=np.arctan2(cells[PRED_SIN, inside], cells[PRED_COS, inside]),
        shape=np.where(cells[PRED_SHAPE, inside] >= 0.5, SHAPE_L, SHAPE_T),
        score=cells[PRED_SCORE, inside],
    )
    return non_maximum_suppression(junctions, config.nms_distance)


def non_maximum_suppression(junctions: Junctions, distance: float) -> Junctions:
    """DMPR-PS's rule: of every two junctions closer than `distance` in both x and y, the lower
    score is dropped (a dropped junction still suppresses others; a tie drops the later one)."""
    n = len(junctions)
    if n < 2:
        return junctions
    close = (np.abs(junctions.x[:, None] - junctions.x[None, :]) < distance) & (
        np.abs(junctions.y[:, None] - junctions.y[None, :]) < distance
    )
    s = junctions.score
    later = np.triu(np.ones((n, n), dtype=bool), k=1)  # [i, j]: j comes after i
    # i loses to a later j with a strictly higher score, or to an earlier j with a score >= its own.
    beaten = (later & (s[None, :] > s[:, None])) | (later.T & (s[None, :] >= s[:, None]))
    suppressed = np.any(close & beaten, axis=1)
    return junctions.select(~suppressed)
