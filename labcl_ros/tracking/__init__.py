"""Tracking of junctions and slots across frames: ego-motion and tracks (no ROS imports)."""
