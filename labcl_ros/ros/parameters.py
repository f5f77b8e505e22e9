"""The node's ROS parameters: one table of names, defaults, descriptions and ranges.

Every `DetectorConfig` field is a parameter named `<section>.<field>` (`decode.score_threshold`,
`slots.depth_parallel_m`, `geometry.metres_per_pixel`), so a params file nests them the same way
the YAML configs do. `load_params_file` reads such a file without a ROS graph (bag replay uses
the node's file), and the node builds its settings from live values with `settings_from_values`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from labcl_ros.config import BACKENDS, ConfigError, DetectorConfig, from_dict, load_yaml, short_repr
from labcl_ros.tracking.config import MOTION_SOURCES, OUTPUT_FRAMES, TrackingConfig

NODE_NAME = "labcl_node"
QOS_RELIABILITY_CHOICES = ("auto", "reliable", "best_effort")
DEVICE_CHOICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: bool | int | float | str
    description: str
    range: tuple[float, float] | None = None
    # Fixed while a model is loaded: read only in labcl_node, set while unconfigured in the lifecycle node.
    read_only: bool = False
    choices: tuple[str, ...] = ()

    def descriptor(self, settable_while_unconfigured: bool = False) -> ParameterDescriptor:
        """The ROS descriptor; `settable_while_unconfigured` for the lifecycle node, whose own check
        refuses a change of a read-only parameter while a model is loaded."""
        description, read_only = self.description, self.read_only
        if read_only:
            description += (" Set only while unconfigured (cleanup first)" if settable_while_unconfigured
                            else " Read only: restart the node to change it")
            read_only = not settable_while_unconfigured
        descriptor = ParameterDescriptor(name=self.name, type=_parameter_type(self.default),
                                         description=description, read_only=read_only)
        if self.choices:
            descriptor.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.range is not None:
            lo, hi = self.range
            if isinstance(self.default, int) and not isinstance(self.default, bool):
                descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                                      step=0.0)]
        return descriptor


def _parameter_type(value: Any) -> int:
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    return ParameterType.PARAMETER_STRING


# Description and range of every DetectorConfig field; the ranges are those of its validate().
_DETECTOR_FIELDS: dict[str, tuple[str, tuple[float, float]]] = {
    "decode.score_threshold": ("Junction confidence a grid cell needs to count", (0.0, 1.0)),
    "decode.boundary": ("Junctions closer than this fraction of the image to its border are dropped", (0.0, 0.49)),
    "decode.nms_distance": ("Junctions closer than this (fraction of the image, in x and y) are merged",
                            (0.0, 1.0)),
    "slots.perpendicular_min_sq": ("Smallest squared entrance length (normalised) of a perpendicular slot",
                                   (0.0, 2.0)),
    "slots.perpendicular_max_sq": ("Largest squared entrance length (normalised) of a perpendicular slot",
                                   (0.0, 2.0)),
    "slots.parallel_min_sq": ("Smallest squared entrance length (normalised) of a parallel slot", (0.0, 2.0)),
    "slots.parallel_max_sq": ("Largest squared entrance length (normalised) of a parallel slot", (0.0, 2.0)),
    "slots.third_point_dot": ("A pair is no slot when a third junction k lies between a and b: "
                              "unit(k - a) . unit(b - k) above this", (-1.0, 1.0)),
    "slots.bridge_angle": ("Tolerance (rad) of a junction direction against the entrance line", (0.0, math.pi)),
    "slots.separator_angle": ("Tolerance (rad) of a junction direction against the entrance normal",
                              (0.0, math.pi)),
    "slots.slanted_angle": ("Separators deviating more than this (rad) from the normal make a slanted slot",
                            (0.0, math.pi / 2)),
    "slots.depth_perpendicular_m": ("Depth (m) drawn for perpendicular slots", (0.0, 50.0)),
    "slots.depth_parallel_m": ("Depth (m) drawn for parallel slots", (0.0, 50.0)),
    "slots.depth_slanted_m": ("Depth (m) drawn for slanted slots", (0.0, 50.0)),
    "geometry.metres_per_pixel": ("Ground distance of one input pixel (PS2.0: 10 m / 600 px)", (1e-6, 10.0)),
    "geometry.origin_u": ("Column of the pixel under the output frame origin; negative: the image centre",
                          (-1.0, 100000.0)),
    "geometry.origin_v": ("Row of the pixel under the output frame origin; negative: the image centre",
                          (-1.0, 100000.0)),
}
_DETECTOR_SECTIONS = ("decode", "slots", "geometry")


def _detector_specs() -> list[ParameterSpec]:
    defaults = DetectorConfig()
    specs = []
    for section in _DETECTOR_SECTIONS:
        for item in dataclasses.fields(getattr(defaults, section)):
            name = f"{section}.{item.name}"
            description, value_range = _DETECTOR_FIELDS[name]  # a new config field must be described here
            specs.append(ParameterSpec(name, getattr(getattr(defaults, section), item.name), description,
                                       value_range))
    return specs


# Description, range (or choices) of every TrackingConfig field; the ranges are those of its validate().
_TRACKING_FIELDS: dict[str, tuple[str, tuple[float, float] | tuple[str, ...] | None]] = {
    "enabled": ("Track junctions and slots across frames and publish tracks/*; off, no odometry is read", None),
    "motion_source": ("Ego-motion between frames: auto (odometry while it covers the image stamps, else the "
                      "images), odometry, image, or none (the car stands still)", MOTION_SOURCES),
    "candidate_threshold": ("Junctions from this score up feed the tracker; from decode.score_threshold up a "
                            "detection confirms its track at once", (0.0, 1.0)),
    "confirm_hits": ("M: detections under the threshold confirm a track after M of the last N frames in view",
                     (1, 100)),
    "confirm_window": ("N of the M-of-N confirmation (frames in view)", (1, 100)),
    "gate_m": ("A detection joins a track within this distance (m)", (1e-3, 10.0)),
    "gate_angle": ("... and within this angle (rad) of the track's direction", (0.0, math.pi)),
    "coast_s": ("A track seen confirm_hits times and then missed in view is kept (coasting) this long (s); "
                "shown while it holds M of its last N frames", (0.0, 3600.0)),
    "out_of_view_s": ("A track out of view is kept this long (s) ...", (0.0, 3600.0)),
    "out_of_view_m": ("... and while within this distance (m) of the car", (0.0, 1000.0)),
    "correction_m": ("The raw junctions correct the ego-motion by up to this shift (m); 0: never", (0.0, 5.0)),
    "measurement_sigma_m": ("Position noise (m) of one detection in the track filter", (1e-4, 10.0)),
    "drift_per_m": ("Growth (m per m driven) of a track's position uncertainty: the ego-motion's drift",
                    (0.0, 1.0)),
    "unknown_motion_s": ("Without a motion estimate the tracks are carried by the last velocity this long (s), "
                         "then reset", (0.0, 60.0)),
    "odometry_max_age_s": ("Odometry older than an image by more than this (s) does not cover it", (0.0, 10.0)),
    "max_speed_m_s": ("Odometry implying a faster motion (m/s) is a jump: a new history", (0.01, 1000.0)),
    "max_yaw_rate": ("Odometry implying a faster turn (rad/s) is a jump", (0.01, 100.0)),
    "image_min_confidence": ("Image motion below this confidence is unknown motion", (0.0, 1.0)),
    "output_frame": ("Frame of tracks/*: vehicle (frame_id at the image's stamp) or odometry (the odometry's "
                     "frame_id)", OUTPUT_FRAMES),
    "publish_tentative": ("Publish tentative tracks too (state 0)", None),
    "keep_on_deactivate": ("Lifecycle node: keep the tracks on deactivate instead of clearing them", None),
}


def _tracking_specs() -> list[ParameterSpec]:
    defaults = TrackingConfig()
    specs = []
    for item in dataclasses.fields(defaults):
        description, limits = _TRACKING_FIELDS[item.name]  # a new tracking field must be described here
        choices = limits if limits and isinstance(limits[0], str) else ()
        value_range = limits if limits and not choices else None
        specs.append(ParameterSpec(f"tracking.{item.name}", getattr(defaults, item.name), description,
                                   value_range, choices=choices))
    return specs


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("model_path", "", "Checkpoint file; empty: the shipped model (labcl_ros/models/"
                  "labcl_light_mixed.pt).", read_only=True),
    ParameterSpec("device", "auto", "Inference device (cuda[:N] falls back to the CPU with a warning when "
                  "CUDA is missing).", read_only=True, choices=(*DEVICE_CHOICES, "cuda:N")),
    ParameterSpec("require_device", False, "Refuse to start when the device asked for is not available, instead "
                  "of falling back to the CPU.", read_only=True),
    ParameterSpec("backend", "auto", "Inference backend: auto (ONNX Runtime on the CPU when installed, else "
                  "torch), torch, or onnx (ONNX Runtime, exported from the checkpoint at the first start and "
                  "cached).", read_only=True, choices=BACKENDS),
    ParameterSpec("compressed", False, "Subscribe to image/compressed (sensor_msgs/CompressedImage, JPEG or "
                  "PNG) instead of image (sensor_msgs/Image).", read_only=True),
    ParameterSpec("qos_reliability", "auto", "Reliability of the image subscription; auto follows the image "
                  "publisher (sensor-data QoS until one appears).", read_only=True,
                  choices=QOS_RELIABILITY_CHOICES),
    ParameterSpec("frame_id", "base_link", "frame_id of the published junctions, slots and debug image"),
    ParameterSpec("publish_debug_image", False, "Publish debug_image: the input with junctions and slots drawn"),
    *_detector_specs(),
    *_tracking_specs(),
)
PARAMETERS_BY_NAME = {spec.name: spec for spec in PARAMETERS}


@dataclass(frozen=True)
class NodeSettings:
    """All parameter values of the node, checked; swapped as a whole when parameters change."""

    model_path: str = ""
    device: str = "auto"
    require_device: bool = False
    backend: str = "auto"
    compressed: bool = False
    qos_reliability: str = "auto"
    frame_id: str = "base_link"
    publish_debug_image: bool = False
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)


def settings_from_values(values: dict[str, Any], source: str = "parameters") -> NodeSettings:
    """NodeSettings from flat parameter values (missing names keep their defaults); a ConfigError
    names the parameter for an unknown name, a wrong type or an inconsistent configuration."""
    unknown = sorted(set(values) - PARAMETERS_BY_NAME.keys())
    if unknown:
        raise ConfigError(f"{source}: unknown parameter '{unknown[0]}' (known: {', '.join(PARAMETERS_BY_NAME)})")
    merged = {spec.name: values.get(spec.name, spec.default) for spec in PARAMETERS}
    for spec in PARAMETERS:
        value = merged[spec.name]
        if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
            merged[spec.name] = value = float(value)  # a params file may write 1 for 1.0
        if type(value) is not type(spec.default):
            raise ConfigError(f"{source}: '{spec.name}' must be {type(spec.default).__name__}, got {short_repr(value)}")
        if spec.range is not None and not spec.range[0] <= value <= spec.range[1]:
            raise ConfigError(f"{source}: '{spec.name}' = {value} is outside [{spec.range[0]}, {spec.range[1]}]")
    if merged["backend"] not in BACKENDS:
        raise ConfigError(f"{source}: 'backend' must be one of {', '.join(BACKENDS)}, got '{merged['backend']}'")
    if merged["qos_reliability"] not in QOS_RELIABILITY_CHOICES:
        raise ConfigError(f"{source}: 'qos_reliability' must be one of {', '.join(QOS_RELIABILITY_CHOICES)}, "
                          f"got '{merged['qos_reliability']}'")
    sections: dict[str, dict[str, Any]] = {section: {} for section in _DETECTOR_SECTIONS}
    for name, value in merged.items():
        section, _, key = name.partition(".")
        if section in sections:
            sections[section][key] = value
    detector = from_dict(DetectorConfig, sections, source)
    tracking = TrackingConfig(**{name.partition(".")[2]: value for name, value in merged.items()
                                 if name.startswith("tracking.")})
    try:
        detector.validate()
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    try:
        tracking.validate()
    except ConfigError as exc:
        raise ConfigError(f"{source}: tracking.{exc}") from exc  # its messages start with the field's name
    plain = {name: merged[name] for name in ("model_path", "device", "require_device", "backend", "compressed",
                                             "qos_reliability", "frame_id", "publish_debug_image")}
    return NodeSettings(**plain, detector=detector, tracking=tracking)


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def load_params_file(path: str | Path, node_name: str = NODE_NAME) -> NodeSettings:
    """The settings a ROS params file (`<node>: ros__parameters: ...`, or `/**`) gives the node."""
    data = load_yaml(path)
    sections = [data[key] for key in ("/**", node_name, f"/{node_name}") if key in data]
    if not sections:
        raise ConfigError(f"{path}: no '{node_name}:' (or '/**:') section")
    values: dict[str, Any] = {}
    for section in sections:
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ConfigError(f"{path}: the '{node_name}' section needs a 'ros__parameters:' mapping")
        values.update(_flatten(section["ros__parameters"]))
    return settings_from_values(values, str(path))
