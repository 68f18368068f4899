"""Fiducial marker families by name: the dictionaries OpenCV's ``cv2.aruco`` ships.

A family is named as OpenCV names its predefined dictionary, without ``DICT_`` and in any case:
``apriltag_36h11`` (AprilTag 36h11, 587 ids), ``4x4_50`` (ArUco 4x4, 50 ids), ``aruco_original``.
The plant renders the markers (:mod:`sitl_plant.tags`) and the companion finds them
(:mod:`companion.markers`) with the same dictionary. A marker's *size* is the side of its black
square (``markerSize`` data cells plus one border cell each side), as AprilTag and ArUco state it.
"""

from __future__ import annotations

import functools

import cv2

__all__ = ["FAMILIES", "dictionary", "cells_across", "check_ids"]

FAMILIES = tuple(sorted({name[5:].lower() for name in dir(cv2.aruco) if name.startswith("DICT_")}))
"""Every family name :func:`dictionary` accepts."""


@functools.cache
def dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary ``name`` (:data:`FAMILIES`); ``ValueError`` naming them otherwise."""
    matches = [attr for attr in dir(cv2.aruco) if attr.startswith("DICT_") and attr[5:].lower() == str(name).lower()]
    if not matches:
        raise ValueError(f"unknown marker family {name!r}; one of {', '.join(FAMILIES)}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, matches[0]))


def cells_across(name: str) -> int:
    """Cells across the black square of a marker of family ``name``: its data cells and the border."""
    return dictionary(name).markerSize + 2


def check_ids(name: str, ids: tuple[int, ...]) -> None:
    """``ValueError`` unless ``ids`` are distinct ids of family ``name``."""
    count = dictionary(name).bytesList.shape[0]
    if len(set(ids)) != len(ids) or not all(0 <= i < count for i in ids):
        raise ValueError(f"marker ids must be distinct and in 0-{count - 1} for {name}, got {list(ids)}")
