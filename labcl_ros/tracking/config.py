"""The tracker's settings: every threshold is a `tracking.<field>` node parameter."""

from __future__ import annotations

import math
from dataclasses import dataclass

from labcl_ros.config import ConfigError, check_range

MOTION_SOURCES = ("auto", "odometry", "image", "none")
OUTPUT_FRAMES = ("vehicle", "odometry")


@dataclass
class TrackingConfig:
    """Junction and slot tracks as fixed points of the ground, moved by the ego-motion."""

    # Off: no track topics, no odometry subscription, the detector runs exactly as without tracking.
    enabled: bool = True
    # auto: odometry while it covers the image stamps, the images otherwise; none: the car stands still.
    motion_source: str = "auto"
    # Junctions from this score up are fed to the tracker; from the node's decode.score_threshold up a
    # detection confirms its track at once, below it a track needs confirm_hits of confirm_window frames.
    # At or above decode.score_threshold the tracker sees the raw junctions alone: the shipped model's
    # junctions under 0.98 were mostly false on the PSDet drives (docs/tracking.md).
    candidate_threshold: float = 0.98
    confirm_hits: int = 3
    confirm_window: int = 5
    # A detection joins a track within this distance, and when both directions are known, this angle.
    gate_m: float = 0.4
    gate_angle: float = 0.7
    # A track seen confirm_hits times and then missed in view is kept (coasting, keeping its ID) this
    # long; it is shown while it holds confirm_hits detections in its last confirm_window frames.
    coast_s: float = 1.0
    # A track out of view is kept this long, and as long as it lies within this distance of the car.
    out_of_view_s: float = 20.0
    out_of_view_m: float = 12.0
    # The raw junctions correct the ego-motion by a shift of up to this much (0: never), so a
    # motion error does not split tracks; kept well under a slot's width, so no slot is taken for
    # its neighbour.
    correction_m: float = 0.6
    # Measurement noise of one detection, and the growth of a track's uncertainty per metre driven
    # (odometry drift), which lets the fused position follow a drifting ego-motion.
    measurement_sigma_m: float = 0.06
    drift_per_m: float = 0.1
    # Without a motion estimate tracks are carried by the last velocity this long, then reset.
    unknown_motion_s: float = 0.5
    # Odometry older than an image's stamp by more than this does not cover it (late or stopped
    # odometry); samples implying more than these speeds are a jump (a reset, a looping bag).
    odometry_max_age_s: float = 0.25
    max_speed_m_s: float = 15.0
    max_yaw_rate: float = 2.0
    # Image motion below this confidence counts as unknown; a cut to another place resets the tracks.
    image_min_confidence: float = 0.3
    # Tracks are published in the vehicle frame at the image's stamp, or in the odometry's frame.
    output_frame: str = "vehicle"
    # Tentative tracks (not yet confirmed) are published too, with state 0.
    publish_tentative: bool = False
    # The lifecycle node's deactivate keeps the tracks (else clears them); after a pause longer than
    # unknown_motion_s without odometry covering it they start again anyway.
    keep_on_deactivate: bool = False

    def validate(self) -> None:
        if self.motion_source not in MOTION_SOURCES:
            raise ConfigError(f"motion_source must be one of {', '.join(MOTION_SOURCES)}, got '{self.motion_source}'")
        if self.output_frame not in OUTPUT_FRAMES:
            raise ConfigError(f"output_frame must be one of {', '.join(OUTPUT_FRAMES)}, got '{self.output_frame}'")
        check_range("candidate_threshold", self.candidate_threshold, 0.0, 1.0)
        for name, lo, hi in (("confirm_hits", 1, 100), ("confirm_window", 1, 100)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ConfigError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
        if self.confirm_hits > self.confirm_window:
            raise ConfigError(f"confirm_hits ({self.confirm_hits}) is larger than confirm_window "
                              f"({self.confirm_window}): no track could ever be confirmed")
        check_range("gate_m", self.gate_m, 1e-3, 10.0)
        check_range("gate_angle", self.gate_angle, 0.0, math.pi)
        check_range("coast_s", self.coast_s, 0.0, 3600.0)
        check_range("out_of_view_s", self.out_of_view_s, 0.0, 3600.0)
        check_range("out_of_view_m", self.out_of_view_m, 0.0, 1000.0)
        check_range("measurement_sigma_m", self.measurement_sigma_m, 1e-4, 10.0)
        check_range("drift_per_m", self.drift_per_m, 0.0, 1.0)
        check_range("unknown_motion_s", self.unknown_motion_s, 0.0, 60.0)
        check_range("odometry_max_age_s", self.odometry_max_age_s, 0.0, 10.0)
        check_range("max_speed_m_s", self.max_speed_m_s, 0.01, 1000.0)
        check_range("max_yaw_rate", self.max_yaw_rate, 0.01, 100.0)
        check_range("image_min_confidence", self.image_min_confidence, 0.0, 1.0)
