"""Result containers shared by decoding, slot inference, evaluation and the adapters.

Junction positions are normalised image coordinates in [0, 1] (x right, y down), as DMPR-PS
uses them; directions are radians in the same frame, atan2(dy, dx).

Labels that say only where a junction is (PSDet) mark what they do not say: shape SHAPE_UNKNOWN
and direction NaN. Training masks those targets out; they are never guessed and stored as truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SHAPE_T = 0
SHAPE_L = 1
SHAPE_UNKNOWN = -1  # a position-only label
SHAPE_NAMES = ("T", "L")


@dataclass
class Junctions:
    """A set of junctions as parallel arrays (struct of arrays keeps the hot paths vectorised)."""

    x: np.ndarray
    y: np.ndarray
    direction: np.ndarray  # NaN in position-only labels
    shape: np.ndarray  # int: SHAPE_T, SHAPE_L, or SHAPE_UNKNOWN in position-only labels
    score: np.ndarray

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.float64).reshape(-1)
        self.y = np.asarray(self.y, dtype=np.float64).reshape(-1)
        self.direction = np.asarray(self.direction, dtype=np.float64).reshape(-1)
        self.shape = np.asarray(self.shape, dtype=np.int64).reshape(-1)
        self.score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        n = len(self.x)
        if not all(len(a) == n for a in (self.y, self.direction, self.shape, self.score)):
            raise ValueError("Junctions arrays must all have the same length")

    @classmethod
    def empty(cls) -> Junctions:
        return cls(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))

    def __len__(self) -> int:
        return len(self.x)

    @property
    def xy(self) -> np.ndarray:
        return np.stack([self.x, self.y], axis=1)

    def select(self, index: np.ndarray) -> Junctions:
        return Junctions(
            self.x[index], self.y[index], self.direction[index], self.shape[index], self.score[index]
        )


SLOT_PERPENDICULAR = 0
SLOT_PARALLEL = 1
SLOT_SLANTED = 2
SLOT_KIND_NAMES = ("perpendicular", "parallel", "slanted")


@dataclass
class Slots:
    """Slots as ordered junction pairs: the entrance runs from junction a to junction b.

    `polygon` holds, per slot, the four corners (a, b, b's far end, a's far end) in the same
    normalised coordinates as the junctions.
    """

    a: np.ndarray
    b: np.ndarray
    score: np.ndarray
    kind: np.ndarray
    polygon: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))

    def __post_init__(self) -> None:
        self.a = np.asarray(self.a, dtype=np.int64).reshape(-1)
        self.b = np.asarray(self.b, dtype=np.int64).reshape(-1)
        self.score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        self.kind = np.asarray(self.kind, dtype=np.int64).reshape(-1)
        self.polygon = np.asarray(self.polygon, dtype=np.float64).reshape(-1, 4, 2)

    @classmethod
    def empty(cls) -> Slots:
        index = np.zeros(0, dtype=np.int64)  # the final dtypes: no conversion in __post_init__
        return cls(index, index.copy(), np.zeros(0), index.copy())

    def __len__(self) -> int:
        return len(self.a)

    @property
    def pairs(self) -> np.ndarray:
        return np.stack([self.a, self.b], axis=1)
