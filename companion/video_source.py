"""Frames from what OpenCV's ``VideoCapture`` opens, and from image folders.

A source is named by one string, as on the ``ibvs-camera`` command line:

* ``0``, ``/dev/video0``: a V4L2 device (a USB or CSI camera);
* a string with ``!`` in it: a GStreamer pipeline ending in ``appsink``
  (``libcamerasrc ! videoconvert ! appsink``; needs an OpenCV built with GStreamer);
* a folder: its images (``.png``, ``.jpg``, ``.jpeg``, ``.bmp``, ``.tif``, ``.tiff``) in name order;
* anything else: a video file or an image sequence pattern (``frame_%04d.png``) FFmpeg reads.

:meth:`VideoSource.frames` yields BGR (H, W, 3) or mono8 (H, W) arrays; with ``loop`` a file or
folder starts over at its end (a device never ends).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

__all__ = ["VideoSource", "SourceError", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class SourceError(RuntimeError):
    """A source cannot be opened or gave nothing; the message says which and why."""


class VideoSource:
    """One camera, video file or image folder (see the module docstring)."""

    def __init__(self, spec: str, loop: bool = False):
        self.spec, self.loop = spec, loop
        self.kind = self._kind(spec)

    @staticmethod
    def _kind(spec: str) -> str:
        if spec.isdigit() or spec.startswith("/dev/video"):
            return "device"
        if "!" in spec:
            return "gstreamer"
        if Path(spec).is_dir():
            return "folder"
        return "file"

    @property
    def live(self) -> bool:
        """A device or pipeline delivers frames at its own rate; files and folders as fast as read."""
        return self.kind in ("device", "gstreamer")

    def fps(self) -> float:
        """The frame rate a file declares (0 if none or not a file)."""
        if self.kind != "file":
            return 0.0
        cap = cv2.VideoCapture(self.spec)
        try:
            return float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        finally:
            cap.release()

    def _capture(self) -> cv2.VideoCapture:
        if self.kind == "device":
            cap = cv2.VideoCapture(int(self.spec) if self.spec.isdigit() else self.spec, cv2.CAP_V4L2)
        elif self.kind == "gstreamer":
            cap = cv2.VideoCapture(self.spec, cv2.CAP_GSTREAMER)
        else:
            cap = cv2.VideoCapture(self.spec)
        if not cap.isOpened():
            raise SourceError(f"OpenCV cannot open {self.kind} {self.spec!r}"
                              + (" (is OpenCV built with GStreamer? cv2.getBuildInformation())" if self.kind == "gstreamer" else ""))
        return cap

    def _folder_images(self) -> list[Path]:
        images = sorted(p for p in Path(self.spec).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not images:
            raise SourceError(f"folder {self.spec} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return images

    def frames(self) -> Iterator[np.ndarray]:
        """The source's frames, in order; raises :class:`SourceError` if it yields none at all."""
        while True:
            count = 0
            if self.kind == "folder":
                for path in self._folder_images():
                    try:
                        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                    except cv2.error:  # its header declares more than the pixel budget: refused undecoded
                        image = None
                    if image is None:
                        raise SourceError(f"{path} is not an image OpenCV reads, or is larger than the pixel budget "
                                          f"({os.environ.get('OPENCV_IO_MAX_IMAGE_PIXELS')} px)")
                    count += 1
                    yield image
            else:
                cap = self._capture()
                try:
                    while True:
                        ok, image = cap.read()
                        if not ok:
                            break
                        count += 1
                        yield image
                finally:
                    cap.release()
            if count == 0:
                raise SourceError(f"{self.kind} {self.spec!r} gave no frames")
            if not self.loop or self.live:
                return
