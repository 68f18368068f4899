"""IBVS companion: the daemon next to a flight controller, its pure core and wire formats."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ibvs-companion")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
