"""Zenoh key expressions of every topic, in one place. ``ns`` is the namespace (default ``ibvs``).

| key | payload | publisher |
|---|---|---|
| ``<ns>/camera/image`` | a frame (:mod:`ibvs_common.image_wire`: raw, JPEG or ROS 2 CDR) | plant / camera |
| ``<ns>/camera/info`` | intrinsics, JSON (:class:`ibvs_common.image_wire.CameraInfo`) | plant / camera |
| ``<ns>/companion/features`` | JSON per frame: ``stamp_ns`` and ``s``, ``points`` or ``rejected`` | companion |
| ``<ns>/truth/pose`` | JSON ground truth, 50 Hz sim time | plant |
| ``<ns>/plant/events`` | JSON ``{time_us, text}`` of every STATUSTEXT | plant |
"""

from __future__ import annotations

__all__ = ["camera_image", "camera_info", "companion_features", "truth_pose", "truth_steps", "plant_events"]


def _key(ns: str, rest: str) -> str:
    return f"{ns.strip('/')}/{rest}"


def camera_image(ns: str) -> str:
    return _key(ns, "camera/image")


def camera_info(ns: str) -> str:
    return _key(ns, "camera/info")


def companion_features(ns: str) -> str:
    return _key(ns, "companion/features")


def truth_pose(ns: str) -> str:
    return _key(ns, "truth/pose")


def truth_steps(ns: str) -> str:
    return _key(ns, "truth/steps")


def plant_events(ns: str) -> str:
    return _key(ns, "plant/events")
