"""Typed configuration for the detector, with strict loading from dictionaries and YAML.

Every threshold of decoding and of the DMPR-PS slot rules lives here, so the node's parameters,
the replay's `--params` file and evaluation all tune the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


# Inference backends of the Detector (labcl_ros.backends); here so that parameter checks need no torch.
BACKENDS = ("auto", "torch", "onnx")


class ConfigError(ValueError):
    """A configuration file or mapping that cannot be used; the message names key and source."""


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxother = 3, 80, 80


def short_repr(value: Any) -> str:
    """repr() for error messages, bounded: a YAML alias or a pickle memo can nest one list 2^40 times
    in a few bytes, and quoting it in full would never finish."""
    return _SHORT.repr(value)


@dataclass
class DecodeConfig:
    """Turning the G x G head outputs into junctions (DMPR-PS `get_predicted_points`)."""

    # Chosen for the shipped model on its validation split (best junction F1 on a plateau from
    # 0.97 to 0.99). Logit compensation trains with log q_k added, so the plain logits used at
    # inference score junctions high: a model trained this way needs a high threshold.
    score_threshold: float = 0.98
    # PS2.0 labels no junction within 40 px of its 600 px border (its positions span 41 to 559 px),
    # so a detection there can only count as false; DMPR-PS's 0.05 (30 px) let those through.
    boundary: float = 40.0 / 600.0
    # Two junctions closer than this in both x and y are one junction (1 / 16 of the image).
    nms_distance: float = 0.0625

    def validate(self) -> None:
        check_range("score_threshold", self.score_threshold, 0.0, 1.0)
        check_range("boundary", self.boundary, 0.0, 0.49)
        check_range("nms_distance", self.nms_distance, 0.0, 1.0)


@dataclass
class SlotConfig:
    """DMPR-PS's geometric slot rules; squared lengths are in normalised image units."""

    perpendicular_min_sq: float = 0.044771278151623496
    perpendicular_max_sq: float = 0.1099427457599304
    parallel_min_sq: float = 0.15057789144568634
    parallel_max_sq: float = 0.44449496544202816
    # A third junction lies between a and b when unit(k - a) . unit(b - k) exceeds this.
    third_point_dot: float = 0.8
    # Angle tolerances (rad) of a junction direction against the entrance and its normal,
    # DMPR-PS's collected values plus its mean angle error.
    bridge_angle: float = 0.09757113548987695 + 0.1384059287593468
    separator_angle: float = 0.284967562063968 + 0.1384059287593468
    # A slot whose separators deviate from the entrance normal by more than this is slanted.
    slanted_angle: float = math.radians(15.0)
    depth_perpendicular_m: float = 5.0
    depth_parallel_m: float = 2.2
    depth_slanted_m: float = 5.0

    def validate(self) -> None:
        for name in ("perpendicular", "parallel"):
            lo, hi = getattr(self, f"{name}_min_sq"), getattr(self, f"{name}_max_sq")
            check_range(f"{name}_min_sq", lo, 0.0, 2.0)
            check_range(f"{name}_max_sq", hi, 0.0, 2.0)
            if lo > hi:
                raise ConfigError(f"{name}_min_sq ({lo}) is larger than {name}_max_sq ({hi})")
        check_range("third_point_dot", self.third_point_dot, -1.0, 1.0)
        check_range("bridge_angle", self.bridge_angle, 0.0, math.pi)
        check_range("separator_angle", self.separator_angle, 0.0, math.pi)
        check_range("slanted_angle", self.slanted_angle, 0.0, math.pi / 2)
        for kind in ("perpendicular", "parallel", "slanted"):
            check_range(f"depth_{kind}_m", getattr(self, f"depth_{kind}_m"), 0.0, 50.0)


@dataclass
class GeometryConfig:
    """Pixel to vehicle frame (REP 103: x forward = image up, y left = image left)."""

    metres_per_pixel: float = 10.0 / 600.0
    # Pixel under the frame origin; negative means the image centre.
    origin_u: float = -1.0
    origin_v: float = -1.0

    def validate(self) -> None:
        check_range("metres_per_pixel", self.metres_per_pixel, 1e-6, 10.0)


@dataclass
class DetectorConfig:
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    slots: SlotConfig = field(default_factory=SlotConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)

    def validate(self) -> None:
        self.decode.validate()
        self.slots.validate()
        self.geometry.validate()


def check_range(name: str, value: float, lo: float, hi: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
        raise ConfigError(f"{name} must be a number, got {short_repr(value)}")
    if not lo <= value <= hi:
        raise ConfigError(f"{name} = {value} is outside [{lo}, {hi}]")


def from_dict(cls: type[T], data: Any, source: str = "<dict>", prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping, refusing unknown keys and wrong types by name."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: '{prefix.rstrip('.') or 'top level'}' must be a mapping, got {short_repr(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs = {}
    for key, value in data.items():
        where = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{source}: unknown key '{where}' (known: {known})")
        kwargs[key] = _coerce(hints[key], value, source, where)
    return cls(**kwargs)


def _coerce(hint: Any, value: Any, source: str, where: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, source, where + ".")
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        hint = options[0]
        origin = typing.get_origin(hint)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is bool and isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    if origin is dict and isinstance(value, dict):
        key_hint, value_hint = typing.get_args(hint) or (Any, Any)
        return {_coerce(key_hint, k, source, f"{where} key {short_repr(k)}"):
                _coerce(value_hint, v, source, f"{where}.{k}") for k, v in value.items()}
    if origin in (list, tuple) and isinstance(value, (list, tuple)):
        (item,) = typing.get_args(hint)[:1] or (Any,)
        items = [_coerce(item, v, source, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if hint is Any:
        return value
    name = getattr(hint, "__name__", str(hint))
    raise ConfigError(f"{source}: '{where}' must be {name}, got {short_repr(value)}")


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a malformed file is a ConfigError naming the file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML ({exc})") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping")
    return data


def load_config(cls: type[T], path: str | Path, section: str | None = None) -> T:
    data = load_yaml(path)
    if section is not None:
        data = data.get(section, {})
    return from_dict(cls, data, str(path))
