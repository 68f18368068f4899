"""The SITL harness: cases, the in-process loop, two-process runs, metrics, figures, reports, ``ibvs-sitl``.

It drives ``companion`` and ``sitl_plant``; nothing imports it.
"""
