"""IBVS companion: the daemon next to a flight controller and its pure core."""

from ibvs_common import __version__

__all__ = ["__version__"]
