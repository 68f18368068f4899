"""The shared floor of the companion and the plant: wire formats, transports, frames, config
loading, logs and the process lifecycle. Neither side's logic lives here; both stand on it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ibvs-companion")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
