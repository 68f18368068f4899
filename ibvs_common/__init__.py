"""The shared floor of the companion and the plant: wire formats, transports, frames, config
loading, logs and the process lifecycle. Neither side's logic lives here; both stand on it."""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenCV's own pixel budget for every image it decodes (frames, files), read when its codecs first
# run: set here, before any module of the project's processes imports cv2 (ibvs_common.image_wire)
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(4096 * 4096))

try:
    __version__ = version("ibvs-companion")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
