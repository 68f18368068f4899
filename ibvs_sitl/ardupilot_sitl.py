"""``ibvs-sitl run --flight-stack ardupilot --ardupilot-bin PATH``: a real ArduCopter SITL binary as
the flight controller, between the plant (its JSON physics backend) and the companion.

Three processes: ``sitl-plant --physics-backend ardupilot-json`` (physics and
camera), ``arducopter --model JSON`` (ArduPilot: EKF3, GUIDED_NOGPS, the rate
loop, the mixer) with ``configs/ardupilot/companion.parm`` and the SITL-only
settings below, and ``ibvs-companion`` with ``configs/ardupilot/companion.toml``
on ArduPilot's SERIAL0 (the level mode: with ``configs/ardupilot/level.parm`` too, and
attitude targets from the companion instead of body rates). In lockstep (the default) that link goes through the plant
(:mod:`sitl_plant.mavlink_relay`), which holds each physics answer until the companion has
answered ArduPilot's newest IMU sample, so a run does not depend on the host's load; with
``--realtime`` ArduPilot sends to the companion's UDP port directly and paces itself by the wall
clock.
ArduPilot binds its other serial ports on TCP (``--base-port``, a free port
here) on every interface, so ``ibvs-sitl`` runs in a private network namespace
as for PX4 (``--host-network`` keeps the host's). Not run in CI (no ArduPilot
binary there): by hand.
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

from companion.config import CompanionConfig, load_companion_config
from ibvs_sitl.shipped import configs_dir
from sitl_plant.config import PlantConfig

__all__ = ["ARDUPILOT_PARM", "ARDUPILOT_LEVEL_PARM", "ARDUPILOT_COMPANION", "LOCKSTEP_SPEEDUP", "SITL_ONLY_PARAMS",
           "ARDUCOPTER_RATE_LOOP_NM_S", "companion_for_ardupilot", "arducopter_args"]

ARDUPILOT_PARM = configs_dir() / "ardupilot" / "companion.parm"
ARDUPILOT_LEVEL_PARM = configs_dir() / "ardupilot" / "level.parm"
ARDUPILOT_COMPANION = configs_dir() / "ardupilot" / "companion.toml"
LOCKSTEP_SPEEDUP = 100
"""ArduPilot's ``--speedup`` in lockstep: high enough that it never sleeps, the plant's answers pace it."""
SITL_ONLY_PARAMS = {
    "ARMING_CHECK": 0,     # SITL has no RC calibration, safety switch or GPS wait worth checking here
    "FS_THR_ENABLE": 0,    # no RC transmitter: no throttle failsafe
    "FS_GCS_ENABLE": 0,
    "SIM_RATE_HZ": 1000,   # one servo packet per 1 ms physics step
}

ARDUCOPTER_RATE_LOOP_NM_S = (0.055, 0.055, 0.0575)
"""What ArduCopter's rate loop applies with ``configs/ardupilot/companion.parm`` (N m per rad/s of
rate error, FLU; measured: 63 % of a step in 7 ms). The companion's rate setpoint ``gyro + tau /
rate_gain_nm_s`` reaches the vehicle as ``tau`` times this over ``rate_gain_nm_s``: 3.7 % of the
law's roll and pitch torque at the shipped 1.5: the paper's mode converges on it, the level
mode does not, so the level mode flies attitude targets instead (``configs/ardupilot/level.parm``).
The plant's emulated ArduCopter applies the whole torque unless its ``FC_RATE_K_*`` are set to
these."""


def companion_for_ardupilot(companion: CompanionConfig, fc_port: int, lockstep: bool = True) -> CompanionConfig:
    """``companion`` (the case's target and gains) with the ArduPilot side of
    ``configs/ardupilot/companion.toml``, listening for ArduPilot (or the plant's relay of its
    link) on UDP ``fc_port``; ``lockstep``: it answers every IMU sample (the relay waits for it).
    The level mode sends attitude targets (``attitude_from_spring``), for ``level.parm``."""
    shipped = load_companion_config(ARDUPILOT_COMPANION, environ={})
    return dc.replace(
        companion,
        mavlink=dc.replace(shipped.mavlink, url=f"udpin:127.0.0.1:{fc_port}"),
        output=dc.replace(shipped.output, mode="rates", attitude_from_spring=companion.level.enabled),
        clock=dc.replace(shipped.clock, lockstep=lockstep),
    )


def arducopter_args(binary: Path, folder: Path, plant: PlantConfig, json_port: int, base_port: int, fc_port: int,
                    truth_attitude: bool = False, realtime: bool = False, level: bool = False) -> list[str]:
    """The ArduCopter SITL command line of a run, its SERIAL0 sent to UDP ``fc_port``; writes the
    SITL-only parameters into ``folder``. ``realtime``: ArduPilot paces itself by the wall clock
    (``--speedup 1``); else it runs as fast as the plant's physics answers (lockstep). ``level``:
    the level mode's parameters (:data:`ARDUPILOT_LEVEL_PARM`) after the shipped ones."""
    extra = dict(SITL_ONLY_PARAMS, FRAME_TYPE=0)
    if truth_attitude:
        extra["AHRS_EKF_TYPE"] = 10  # SITL's truth instead of EKF3
    sitl_parm = folder.resolve() / "sitl-only.parm"
    sitl_parm.write_text("".join(f"{k} {v}\n" for k, v in extra.items()))
    g = plant.gps
    return [str(binary), "--model", "JSON", "--speedup", "1" if realtime else str(LOCKSTEP_SPEEDUP), "--wipe", "--sim-address", "127.0.0.1",
            "--sim-port-out", str(json_port), "--base-port", str(base_port), "--serial0", f"udpclient:127.0.0.1:{fc_port}",
            "--home", f"{g.origin_lat_deg},{g.origin_lon_deg},0,0", "--defaults", ",".join(map(str, [ARDUPILOT_PARM, *([ARDUPILOT_LEVEL_PARM] if level else []), sitl_parm]))]
