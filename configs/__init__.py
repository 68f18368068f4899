"""The configuration files shipped with the package (cases, plant, companion, SITL pair, systemd unit).

This folder is the repository's ``configs/``, installed as ``ibvs_sitl/configs``; ``ibvs-sitl`` reads it
with :mod:`importlib.resources` and ``ibvs-sitl init DIR`` copies it out.
"""
