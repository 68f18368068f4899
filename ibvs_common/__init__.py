"""The shared floor of the companion and the plant: wire formats, transports, frames, config
loading, logs and the process lifecycle. Neither side's logic lives here; both stand on it."""

import os

# OpenCV's own pixel budget for every image it decodes (frames, files), read when its codecs first
# run: set here, before any module of the project's processes imports cv2 (ibvs_common.image_wire)
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(4096 * 4096))


def __getattr__(name: str):
    """``__version__``, looked up when first asked for: ``importlib.metadata`` costs ~0.1 s to
    import, which a container's HEALTHCHECK (``python3 -m ibvs_common.health``) should not pay."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("ibvs-companion")
    except PackageNotFoundError:  # run from a source tree that was never installed
        found = "0+unknown"
    globals()["__version__"] = found
    return found
