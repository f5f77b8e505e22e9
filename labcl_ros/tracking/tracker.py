"""Junction and slot tracks: fixed points of the ground, seen again frame after frame.

Each frame brings the detections (down to `candidate_threshold`) in the vehicle frame and the
car's motion since the previous frame. Junction tracks live in a world frame of the tracker's own
(the first frame's vehicle frame, carried along by the motions); detections join them by a gated
Hungarian assignment, positions and directions are fused by a static-landmark Kalman filter
whose uncertainty grows with the distance driven (so a drifting odometry is followed), and the
shape is a score-weighted vote. Slot tracks reference their two junction tracks.

States: tentative until confirmed (a detection at or above the operating threshold confirms at
once, so the tracked output never loses what the raw output has; below it, `confirm_hits` of the
last `confirm_window` frames in view), confirmed while detected, coasting while missed (up to
`coast_s` in view, `out_of_view_s` and `out_of_view_m` out of it), then deleted. IDs are uint32,
one counter for junctions and slots, never reused within a tracker's life.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from labcl_ros.config import DetectorConfig
from labcl_ros.decoding import inside_boundary
from labcl_ros.detector import Detection, image_slots
from labcl_ros.geometry import direction_from_pixels, pixel_yaw_to_vehicle, slot_geometry, vehicle_to_pixels
from labcl_ros.slots import slot_depths
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions, Slots
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.ego_motion import Motion
from labcl_ros.tracking.se2 import IDENTITY, apply, between, compose, distance, inverse, wrap
from labcl_ros.vehicle_frame import VehicleFrame

TENTATIVE, CONFIRMED, COASTING = 0, 1, 2
NS = 1_000_000_000
_NO_MATCH = 1e9
MIN_ANCHORS = 2  # raw junctions that must agree on a motion correction


@dataclass(frozen=True)
class TrackFields:
    """What a published track adds to a junction or slot, one row per track."""

    track_id: np.ndarray  # uint32
    hits: np.ndarray  # uint32: detections so far
    age_s: np.ndarray  # float32: seconds since the last detection
    state: np.ndarray  # uint8: TENTATIVE, CONFIRMED or COASTING


@dataclass(frozen=True)
class TrackedFrame:
    """The published tracks at one frame's stamp, in that frame's vehicle frame: `frame` holds
    junction and slot tracks exactly as a detection's `VehicleFrame` holds detections (its slot
    indices point into its junctions), and the track fields run parallel to them."""

    frame: VehicleFrame
    junctions: TrackFields
    slots: TrackFields
    reset: bool  # the tracks were started afresh at this frame (cut, reset or motion lost)

    def in_image(self, config: DetectorConfig) -> TracksInImage:
        """The tracks inside the part of the image where the detector reports junctions (within
        `decode.boundary`), in normalised coordinates of the image, as a detection holds them: what
        a scorer reads from a prediction file. Slots need both junctions inside. The tracks must be
        in the vehicle frame."""
        frame = self.frame
        width, height = frame.image_size
        junctions = image_junctions(frame.uv, frame.yaw, frame.shape, frame.score, frame.image_size)
        keep = np.nonzero(inside_boundary(junctions.x, junctions.y, config.decode.boundary))[0]
        junctions = junctions.select(keep)
        new_index = np.full(len(frame), -1, dtype=np.int64)
        new_index[keep] = np.arange(len(keep))
        a, b = new_index[frame.slot_a], new_index[frame.slot_b]
        both = (a >= 0) & (b >= 0)
        u, v = vehicle_to_pixels(frame.corners[both, :, 0], frame.corners[both, :, 1], config.geometry,
                                 frame.image_size)
        slots = Slots(a[both], b[both], frame.slot_score[both], frame.slot_kind[both],
                      np.stack([u / width, v / height], axis=-1))
        return TracksInImage(junctions, slots, self.junctions.track_id[keep], self.slots.track_id[both])


@dataclass(frozen=True)
class TracksInImage:
    junctions: Junctions  # normalised coordinates of the image
    slots: Slots  # indices into `junctions`
    junction_ids: np.ndarray  # uint32 track IDs, parallel to junctions
    slot_ids: np.ndarray  # parallel to slots


@dataclass
class _SlotTrack:
    track_id: int
    into: np.ndarray  # unit direction into the slot, world frame
    kind_votes: np.ndarray  # (3,) score-weighted
    score: float
    hits: int
    history: int  # bit i: detected i in-view frames ago
    window: int  # in-view frames seen, up to confirm_window
    state: int
    last_seen_ns: int
    coast_from_ns: int  # last detection or entry into view, whichever is later
    in_view: bool = True


@dataclass
class _Junctions:
    """Junction tracks as parallel arrays (struct of arrays: the per-frame work is vectorised)."""

    track_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # world frame
    variance: np.ndarray = field(default_factory=lambda: np.zeros(0))  # isotropic, m^2
    direction: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # world frame, not normalised
    shape_votes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))  # highest detection score
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    history: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    window: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    state: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_seen_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    coast_from_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    in_view: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.track_id)

    def keep(self, mask: np.ndarray) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name)[mask])

    def extend(self, other: _Junctions) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, np.concatenate([getattr(self, name), getattr(other, name)]))


class Tracker:
    """Tracks of one camera stream; `update` once per frame, in stamp order."""

    def __init__(self, config: TrackingConfig, detector: DetectorConfig) -> None:
        config.validate()
        self.config = config
        self.detector = detector
        self._junctions = _Junctions()
        self._slots: dict[tuple[int, int], _SlotTrack] = {}
        self._next_id = 1  # 0 is left unused: a zeroed field is never a track
        self._pose = IDENTITY.copy()  # this frame's vehicle frame in the tracker's world
        self._velocity: np.ndarray | None = None  # the last known motion per second
        self._last_known_ns: int | None = None
        self._last_ns: int | None = None
        self.resets = 0
        self.corrected = 0  # frames whose motion the junctions corrected
        self.recovered = 0  # frames whose motion only the junctions gave

    @property
    def next_id(self) -> int:
        return self._next_id

    @property
    def live_tracks(self) -> int:
        """Junction and slot tracks held now, in every state."""
        return len(self._junctions) + len(self._slots)

    def reset(self, keep_velocity: bool = False) -> None:
        """Start afresh: every track deleted; IDs go on counting. `keep_velocity` after a cut: the
        scene changed, the car did not, so the next frames can still be predicted and checked."""
        self._junctions = _Junctions()
        self._slots = {}
        self._pose = IDENTITY.copy()
        if not keep_velocity:
            self._velocity = None
            self._last_known_ns = None
        self.resets += 1

    def update(self, detections: VehicleFrame, confirming: np.ndarray, confirming_slots: np.ndarray,
               stamp_ns: int, motion: Motion) -> TrackedFrame:
        """`detections`: the frame's junctions and slots down to the candidate threshold;
        `confirming` (bool per junction) and `confirming_slots` (bool per slot) mark those of the
        raw output, which confirm their tracks at once."""
        previous_pose = self._pose.copy()
        reset = self._move(stamp_ns, motion, detections.xy[confirming])
        step_m = 0.0 if reset else distance(between(previous_pose, self._pose))
        tracks = self._junctions
        std = np.sqrt(tracks.variance) + self.config.drift_per_m * step_m
        tracks.variance = std * std
        self._update_views(detections.image_size, stamp_ns)
        world_xy = apply(self._pose, detections.xy)
        world_yaw = wrap(detections.yaw + self._pose[2])
        track_of = self._associate(world_xy, world_yaw)
        self._fuse(track_of, world_xy, world_yaw, detections, confirming, stamp_ns)
        # Ageing deletes tracks and so moves rows: the detections hold on to the track IDs.
        matched_id = np.where(track_of >= 0, tracks.track_id[track_of.clip(0)] if len(tracks) else -1, -1)
        self._age_junctions(track_of, stamp_ns)
        track_of = self._start_junctions(matched_id, world_xy, world_yaw, detections, confirming, stamp_ns)
        self._update_slots(track_of, detections, confirming_slots, stamp_ns)
        self._last_ns = stamp_ns
        return self._published(detections.image_size, stamp_ns, reset)

    # Motion -------------------------------------------------------------------------------

    def _move(self, stamp_ns: int, motion: Motion, anchors: np.ndarray) -> bool:
        """Carry the world pose by the motion, corrected by the junctions: the raw detections
        (`anchors`, vehicle frame) are precise fixed points, so the shift that puts the established
        tracks onto them mends the motion's error, and where the motion is unknown, or the images
        called it a cut, they can still show the car moved on over the same ground. True when the
        tracks had to start again."""
        dt = (stamp_ns - self._last_ns) / NS if self._last_ns is not None else 0.0
        if self._last_ns is not None and dt < 0:
            self.reset()  # time ran backwards: a bag that loops, a clock reset
            return True
        if motion.delta is not None:
            predicted = compose(self._pose, motion.delta)
        elif self._velocity is not None and self._last_known_ns is not None and (
                stamp_ns - self._last_known_ns) / NS <= self.config.unknown_motion_s:
            predicted = compose(self._pose, self._velocity * dt)  # the last velocity carries it
        else:
            predicted = None
        if predicted is not None:
            correction, inliers = self._junction_correction(predicted, anchors)
            # Below what the anchors' own scatter gives, a shift would only add their noise.
            noise = 2.0 * self.config.measurement_sigma_m / np.sqrt(max(inliers, 1))
            if inliers >= MIN_ANCHORS and np.linalg.norm(correction) > noise:
                predicted = compose(predicted, np.array([-correction[0], -correction[1], 0.0]))
                self.corrected += 1
            if motion.delta is not None or inliers >= MIN_ANCHORS:
                if motion.delta is None:
                    self.recovered += 1
                if dt > 0:
                    self._velocity = between(self._pose, predicted) / dt
                self._pose = predicted
                self._last_known_ns = stamp_ns
                return False
        if motion.cut or predicted is None:
            had_tracks = len(self._junctions) > 0
            if had_tracks or motion.cut:
                self.reset(keep_velocity=motion.cut)
            return had_tracks
        self._pose = predicted  # unknown for now: coasting on the last velocity
        return False

    def _junction_correction(self, pose: np.ndarray, anchors: np.ndarray) -> tuple[np.ndarray, int]:
        """The shift (vehicle frame) that puts the most established tracks within
        `measurement_sigma_m` x 3 of an anchor, searched among the track-to-anchor offsets up to
        `correction_m`, refined as the mean of its inliers' offsets; and how many anchors it fits."""
        tracks = self._junctions
        if self.config.correction_m <= 0 or len(anchors) < MIN_ANCHORS or len(tracks) < MIN_ANCHORS:
            return np.zeros(2), 0
        established = tracks.state != TENTATIVE  # confirmed by a raw detection at least once
        predicted = apply(inverse(pose), tracks.xy[established])
        if len(predicted) < MIN_ANCHORS:
            return np.zeros(2), 0
        offsets = (anchors[None, :, :] - predicted[:, None, :]).reshape(-1, 2)
        offsets = offsets[np.linalg.norm(offsets, axis=1) <= self.config.correction_m]
        if len(offsets) == 0:
            return np.zeros(2), 0
        tolerance = 3.0 * self.config.measurement_sigma_m
        # (candidate, track, anchor) distances once shifted: at most a few hundred candidates.
        shifted = predicted[None, :, None, :] + offsets[:, None, None, :] - anchors[None, None, :, :]
        near = np.linalg.norm(shifted, axis=3) <= tolerance
        fitted = near.any(axis=1).sum(axis=1)  # anchors with a track near, per candidate
        best = int(np.argmax(fitted - 1e-3 * np.linalg.norm(offsets, axis=1)))  # ties: the smaller shift
        if fitted[best] < MIN_ANCHORS:
            return np.zeros(2), int(fitted[best])
        pairs = np.argwhere(near[best])
        refined = (anchors[pairs[:, 1]] - predicted[pairs[:, 0]]).mean(axis=0)
        return refined, int(fitted[best])

    # Junction tracks ----------------------------------------------------------------------

    def _update_views(self, image_size: tuple[int, int], stamp_ns: int) -> None:
        """Which tracks the image can see now; a track entering the view may coast from now."""
        tracks = self._junctions
        in_view = self._visible(apply(inverse(self._pose), tracks.xy), image_size)
        entering = in_view & ~tracks.in_view
        tracks.coast_from_ns = np.where(entering, np.maximum(tracks.coast_from_ns, stamp_ns), tracks.coast_from_ns)
        tracks.in_view = in_view

    def _visible(self, vehicle_xy: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """Inside the part of the image where the detector reports junctions (the decoder's
        border left out): where a track can be seen, and where it is published for scoring."""
        width, height = image_size
        u, v = vehicle_to_pixels(vehicle_xy[:, 0], vehicle_xy[:, 1], self.detector.geometry, image_size)
        return inside_boundary(u / width, v / height, self.detector.decode.boundary)

    def _associate(self, world_xy: np.ndarray, world_yaw: np.ndarray) -> np.ndarray:
        """The track index of each detection, -1 for none: Hungarian assignment on distance, gated
        by distance and (where the track has a direction) by angle."""
        tracks = self._junctions
        track_of = np.full(len(world_xy), -1, dtype=np.int64)
        if len(tracks) == 0 or len(world_xy) == 0:
            return track_of
        gap = np.linalg.norm(tracks.xy[:, None, :] - world_xy[None, :, :], axis=2)
        track_yaw = np.arctan2(tracks.direction[:, 1], tracks.direction[:, 0])
        turn = np.abs(wrap(track_yaw[:, None] - world_yaw[None, :]))
        allowed = (gap <= self.config.gate_m) & (turn <= self.config.gate_angle)
        rows = np.nonzero(allowed.any(axis=1))[0]  # only tracks near some detection enter the assignment
        if len(rows) == 0:
            return track_of
        cost = np.where(allowed[rows], gap[rows], _NO_MATCH)
        chosen_rows, columns = linear_sum_assignment(cost)
        good = cost[chosen_rows, columns] < _NO_MATCH
        track_of[columns[good]] = rows[chosen_rows[good]]
        return track_of

    def _fuse(self, track_of: np.ndarray, world_xy: np.ndarray, world_yaw: np.ndarray, detections: VehicleFrame,
              confirming: np.ndarray, stamp_ns: int) -> None:
        matched = np.nonzero(track_of >= 0)[0]
        if len(matched) == 0:
            return
        tracks, rows = self._junctions, track_of[matched]
        noise = self.config.measurement_sigma_m ** 2
        gain = tracks.variance[rows] / (tracks.variance[rows] + noise)
        tracks.xy[rows] += gain[:, None] * (world_xy[matched] - tracks.xy[rows])
        tracks.variance[rows] *= 1.0 - gain
        unit = np.stack([np.cos(world_yaw[matched]), np.sin(world_yaw[matched])], axis=1)
        tracks.direction[rows] = (1.0 - gain[:, None]) * _normalised(tracks.direction[rows]) + gain[:, None] * unit
        score = detections.score[matched]
        tracks.shape_votes[rows, detections.shape[matched].clip(SHAPE_T, SHAPE_L)] += score
        tracks.score[rows] = np.maximum(tracks.score[rows], score)
        tracks.hits[rows] += 1
        tracks.last_seen_ns[rows] = stamp_ns
        tracks.coast_from_ns[rows] = stamp_ns
        promote = confirming[matched] | (tracks.state[rows] != TENTATIVE)
        tracks.state[rows] = np.where(promote, CONFIRMED, tracks.state[rows])

    def _age_junctions(self, track_of: np.ndarray, stamp_ns: int) -> None:
        """The M-of-N window over in-view frames, coasting, and deletion."""
        config, tracks = self.config, self._junctions
        hit = np.zeros(len(tracks), bool)
        hit[track_of[track_of >= 0]] = True
        counted = tracks.in_view | hit
        full = (1 << config.confirm_window) - 1
        tracks.history = np.where(counted, ((tracks.history << 1) | hit) & full, tracks.history)
        tracks.window = np.where(counted, np.minimum(tracks.window + 1, config.confirm_window), tracks.window)
        hits_in_window = np.bitwise_count(tracks.history.astype(np.uint64)).astype(np.int64)
        tentative = tracks.state == TENTATIVE
        tracks.state = np.where(tentative & (hits_in_window >= config.confirm_hits), CONFIRMED, tracks.state)
        # Only a track seen confirm_hits times coasts; one confirmed by a single strong detection
        # goes back to tentative when missed, so a false detection is not carried on. (A coasting
        # track is shown only while it also holds M of its last N frames: see `_published`.)
        established = tracks.hits >= config.confirm_hits
        tracks.state = np.where((tracks.state == CONFIRMED) & ~hit, np.where(established, COASTING, TENTATIVE),
                                tracks.state)
        misses = tracks.window - hits_in_window
        tentative = tracks.state == TENTATIVE
        hopeless = tentative & ((misses > config.confirm_window - config.confirm_hits) | ~tracks.in_view)
        coasting = tracks.state == COASTING
        since_seen = (stamp_ns - tracks.last_seen_ns) / NS
        missed_in_view = tracks.in_view & ((stamp_ns - tracks.coast_from_ns) / NS > config.coast_s)
        far = np.linalg.norm(apply(inverse(self._pose), tracks.xy), axis=1) > config.out_of_view_m
        expired = coasting & (missed_in_view | (since_seen > config.out_of_view_s) | far)
        tracks.keep(~(hopeless | expired))

    def _start_junctions(self, matched_id: np.ndarray, world_xy: np.ndarray, world_yaw: np.ndarray,
                         detections: VehicleFrame, confirming: np.ndarray, stamp_ns: int) -> np.ndarray:
        """New tracks for the detections whose track is none or was just deleted; returns the
        track row of every detection."""
        tracks = self._junctions
        rows = np.searchsorted(tracks.track_id, matched_id).clip(0, max(len(tracks) - 1, 0))
        alive = (matched_id >= 0) & (len(tracks) > 0)
        alive &= tracks.track_id[rows] == matched_id if len(tracks) else alive
        track_of = np.where(alive, rows, -1)
        new = np.nonzero(track_of < 0)[0]
        if len(new):
            count = len(new)
            votes = np.zeros((count, 2))
            votes[np.arange(count), detections.shape[new].clip(SHAPE_T, SHAPE_L)] = detections.score[new]
            born = _Junctions(
                track_id=np.arange(self._next_id, self._next_id + count, dtype=np.int64), xy=world_xy[new].copy(),
                variance=np.full(count, self.config.measurement_sigma_m ** 2),
                direction=np.stack([np.cos(world_yaw[new]), np.sin(world_yaw[new])], axis=1),
                shape_votes=votes, score=detections.score[new].copy(), hits=np.ones(count, np.int64),
                history=np.ones(count, np.int64), window=np.ones(count, np.int64),
                state=np.where(confirming[new] | (self.config.confirm_hits <= 1), CONFIRMED, TENTATIVE),
                last_seen_ns=np.full(count, stamp_ns, np.int64), coast_from_ns=np.full(count, stamp_ns, np.int64),
                in_view=np.ones(count, bool))
            self._next_id += count
            track_of[new] = len(tracks) + np.arange(count)
            tracks.extend(born)
        return track_of

    # Slot tracks --------------------------------------------------------------------------

    def _update_slots(self, track_of: np.ndarray, detections: VehicleFrame, confirming_slots: np.ndarray,
                      stamp_ns: int) -> None:
        config, tracks = self.config, self._junctions
        alive = {int(track_id): row for row, track_id in enumerate(tracks.track_id)}
        seen: set[tuple[int, int]] = set()
        detection_ids = tracks.track_id[track_of]  # every detection has a track by now
        for k in range(detections.slot_count):
            key = (int(detection_ids[detections.slot_a[k]]), int(detection_ids[detections.slot_b[k]]))
            self._observe_slot(key, detections.slots.yaw[k], float(detections.slot_score[k]),
                               int(detections.slot_kind[k]), bool(confirming_slots[k]), stamp_ns)
            seen.add(key)
        # DMPR-PS's rules on the junction tracks in view: a slot whose junction was missed in this
        # frame (or never paired in the same frame) is still seen, as the slot of its two tracks.
        for key, yaw, score, kind in self._slots_of_tracks(detections.image_size):
            if key not in seen:
                self._observe_slot(key, yaw, score, kind, False, stamp_ns)
                seen.add(key)
        full = (1 << config.confirm_window) - 1
        for key, slot in list(self._slots.items()):
            rows = (alive.get(key[0]), alive.get(key[1]))
            if rows[0] is None or rows[1] is None:
                del self._slots[key]  # a junction track is gone: so is the slot
                continue
            hit = key in seen
            in_view = bool(tracks.in_view[rows[0]] and tracks.in_view[rows[1]])
            if in_view and not slot.in_view:
                slot.coast_from_ns = max(slot.coast_from_ns, stamp_ns)
            slot.in_view = in_view
            if in_view or hit:
                slot.history = ((slot.history << 1) | hit) & full
                slot.window = min(slot.window + 1, config.confirm_window)
            hits_in_window = slot.history.bit_count()
            if slot.state == TENTATIVE and hits_in_window >= config.confirm_hits:
                slot.state = CONFIRMED
            # A slot coasts while both its junction tracks are shown (their M of N decides).
            if slot.state == CONFIRMED and not hit:
                slot.state = COASTING if slot.hits >= config.confirm_hits else TENTATIVE
            since_seen = (stamp_ns - slot.last_seen_ns) / NS
            if slot.state == TENTATIVE:
                hopeless = slot.window - hits_in_window > config.confirm_window - config.confirm_hits
                if hopeless or not in_view:
                    del self._slots[key]
                continue
            missed_in_view = in_view and (stamp_ns - slot.coast_from_ns) / NS > config.coast_s
            if slot.state == COASTING and (missed_in_view or since_seen > config.out_of_view_s):
                del self._slots[key]

    def _observe_slot(self, key: tuple[int, int], yaw: float, score: float, kind: int, confirming: bool,
                      stamp_ns: int) -> None:
        """One sighting of the slot between junction tracks `key` (its direction `yaw` in the vehicle frame)."""
        into = np.array([np.cos(yaw + self._pose[2]), np.sin(yaw + self._pose[2])])
        slot = self._slots.get(key)
        if slot is None:
            slot = self._slots[key] = _SlotTrack(self._next_id, into, np.zeros(3), score, 0, 0, 0, TENTATIVE,
                                                 stamp_ns, stamp_ns)
            self._next_id += 1
        else:
            gain = 1.0 / min(slot.hits + 1, 10)
            slot.into = _normalised((1.0 - gain) * slot.into + gain * into)
        slot.kind_votes[kind] += score
        slot.score = max(slot.score, score)
        slot.hits += 1
        slot.last_seen_ns = slot.coast_from_ns = stamp_ns
        if confirming or slot.state != TENTATIVE:
            slot.state = CONFIRMED

    def _slots_of_tracks(self, image_size: tuple[int, int]) -> list[tuple[tuple[int, int], float, float, int]]:
        """The slots the rules find among the confirmed and coasting junction tracks in view:
        (track IDs, direction into the slot in the vehicle frame, score, kind) each."""
        tracks = self._junctions
        rows = np.nonzero(tracks.in_view & (tracks.state != TENTATIVE))[0]
        if len(rows) < 2:
            return []
        xy = apply(inverse(self._pose), tracks.xy[rows])
        u, v = vehicle_to_pixels(xy[:, 0], xy[:, 1], self.detector.geometry, image_size)
        yaw = wrap(np.arctan2(tracks.direction[rows, 1], tracks.direction[rows, 0]) - self._pose[2])
        junctions = image_junctions(np.stack([u, v], axis=1), yaw, tracks.shape_votes[rows].argmax(axis=1),
                                    tracks.score[rows], image_size)
        slots = image_slots(junctions, image_size, self.detector)
        if len(slots) == 0:
            return []
        into = VehicleFrame.from_detection(Detection(junctions, slots, image_size), self.detector).slots.yaw
        ids = tracks.track_id[rows]
        return [((int(ids[a]), int(ids[b])), float(y), float(score), int(kind))
                for a, b, y, score, kind in zip(slots.a, slots.b, into, slots.score, slots.kind)]

    # Output -------------------------------------------------------------------------------

    def _published(self, image_size: tuple[int, int], stamp_ns: int, reset: bool) -> TrackedFrame:
        """Confirmed and coasting tracks (and tentative ones when asked for) in this frame's
        vehicle frame. A confirmed track is scored at least the operating threshold: confirming
        it said as much, so a scorer at that threshold counts it."""
        config, tracks = self.config, self._junctions
        # A coasting track is shown while it holds M of its last N frames in view: kept longer (up
        # to coast_s) it keeps its ID through a longer gap, but a flickering one is not shown.
        recent = np.bitwise_count(tracks.history.astype(np.uint64)).astype(np.int64) >= config.confirm_hits
        shown = (tracks.state == CONFIRMED) | ((tracks.state == COASTING) & (recent | ~tracks.in_view))
        if config.publish_tentative:
            shown |= tracks.state == TENTATIVE
        rows = np.nonzero(shown)[0]
        to_vehicle = inverse(self._pose)
        xy = apply(to_vehicle, tracks.xy[rows])
        yaw = wrap(np.arctan2(tracks.direction[rows, 1], tracks.direction[rows, 0]) - self._pose[2])
        threshold = self.detector.decode.score_threshold
        score = np.where(tracks.state[rows] != TENTATIVE, np.maximum(tracks.score[rows], threshold),
                         tracks.score[rows])
        u, v = vehicle_to_pixels(xy[:, 0], xy[:, 1], self.detector.geometry, image_size)
        index_of = {int(tracks.track_id[row]): k for k, row in enumerate(rows)}
        slot_keys = [key for key, slot in self._slots.items()
                     if (slot.state != TENTATIVE or config.publish_tentative) and key[0] in index_of
                     and key[1] in index_of]
        slots = [self._slots[key] for key in slot_keys]
        a = np.array([index_of[key[0]] for key in slot_keys], dtype=np.int64)
        b = np.array([index_of[key[1]] for key in slot_keys], dtype=np.int64)
        kind = np.array([int(np.argmax(slot.kind_votes)) for slot in slots], dtype=np.int64)
        into = apply(np.array([0.0, 0.0, -self._pose[2]]), np.array([slot.into for slot in slots]).reshape(-1, 2))
        depth = slot_depths(kind, self.detector.slots)
        ends_a, ends_b = xy[a].reshape(-1, 2), xy[b].reshape(-1, 2)
        corners = np.stack([ends_a, ends_b, ends_b + depth[:, None] * into, ends_a + depth[:, None] * into], axis=1)
        slot_state = np.array([slot.state for slot in slots], dtype=np.uint8)
        slot_score = np.array([slot.score for slot in slots], dtype=np.float64)
        slot_score = np.where(slot_state != TENTATIVE, np.maximum(slot_score, threshold), slot_score)
        frame = VehicleFrame(xy, yaw, score, tracks.shape_votes[rows].argmax(axis=1) if len(rows) else
                             np.zeros(0, np.int64), np.stack([u, v], axis=1).reshape(-1, 2), a, b, kind, slot_score,
                             corners.reshape(-1, 4, 2), slot_geometry(corners.reshape(-1, 4, 2), depth), image_size)
        junction_fields = TrackFields(
            tracks.track_id[rows].astype(np.uint32), tracks.hits[rows].astype(np.uint32),
            ((stamp_ns - tracks.last_seen_ns[rows]) / NS).astype(np.float32), tracks.state[rows].astype(np.uint8))
        slot_fields = TrackFields(
            np.array([slot.track_id for slot in slots], dtype=np.uint32),
            np.array([slot.hits for slot in slots], dtype=np.uint32),
            np.array([(stamp_ns - slot.last_seen_ns) / NS for slot in slots], dtype=np.float32), slot_state)
        return TrackedFrame(frame, junction_fields, slot_fields, reset)


def image_junctions(uv: np.ndarray, yaw: np.ndarray, shape: np.ndarray, score: np.ndarray,
                    image_size: tuple[int, int]) -> Junctions:
    """Junctions at pixels `uv` with vehicle-frame directions `yaw`, in the normalised image
    coordinates a detection holds them in (what the slot rules and the scorers read)."""
    width, height = image_size
    direction = direction_from_pixels(pixel_yaw_to_vehicle(yaw), image_size)
    return Junctions(uv[:, 0] / width, uv[:, 1] / height, direction, shape, score)


def _normalised(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)
