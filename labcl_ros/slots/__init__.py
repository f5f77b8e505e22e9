"""DMPR-PS's geometric slot rules, vectorised over all junction pairs, and slot polygons."""

from labcl_ros.slots.rules import infer_slots, slot_depths

__all__ = ["infer_slots", "slot_depths"]
