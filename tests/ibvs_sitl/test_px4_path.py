"""``ibvs-sitl run --flight-stack px4 --px4-build DIR`` without a PX4 build (CI has none; a real
one is flown by hand, docs/px4.md): the build folder checked, PX4's ``etc`` copied with the
airframe and the build left untouched, a free instance's ports, the companion on PX4's link."""

import pytest
import socket
import subprocess
import sys

import numpy as np

from companion.config import CompanionConfig
from ibvs_sitl.px4_sitl import PX4_AIRFRAME, PX4_MODEL, companion_for_px4, free_px4_instance, px4_binary, px4_command, simulator_port


def _fake_build(tmp_path):
    build = tmp_path / "build"
    (build / "bin").mkdir(parents=True)
    (build / "bin" / "px4").write_text("#!/bin/sh\n")
    airframes = build / "etc" / "init.d-posix" / "airframes"
    airframes.mkdir(parents=True)
    (airframes / "10016_none_iris").write_text("# PX4's own\n")
    return build


def test_a_build_folder_needs_the_binary_and_its_etc(tmp_path):
    assert px4_binary(tmp_path) is None
    build = _fake_build(tmp_path)
    assert px4_binary(build) == build / "bin" / "px4"


def test_px4_gets_a_copy_of_its_etc_with_the_airframe_and_the_build_is_untouched(tmp_path):
    build = _fake_build(tmp_path)
    args, env, cwd = px4_command(build, tmp_path / "run", 3)
    etc = tmp_path / "run" / "px4" / "etc"
    assert args == [str((build / "bin" / "px4").resolve()), "-i", "3", "-d", str(etc)]
    assert env == {"PX4_SIM_MODEL": PX4_MODEL} and cwd.is_dir()
    assert (etc / "init.d-posix" / "airframes" / PX4_AIRFRAME.name).read_text() == PX4_AIRFRAME.read_text()
    assert PX4_AIRFRAME.name.endswith("_" + PX4_MODEL)  # PX4 finds an airframe by the model's name
    assert sorted(p.name for p in (build / "etc" / "init.d-posix" / "airframes").iterdir()) == ["10016_none_iris"]


def test_a_taken_simulator_port_moves_to_the_next_instance():
    first = free_px4_instance()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", simulator_port(first)))  # loopback: PX4 binds every interface, so that port is taken
        assert free_px4_instance() > first


def test_the_companion_listens_where_px4_sends_and_is_out_of_lockstep():
    c = companion_for_px4(CompanionConfig(), 2)
    assert c.mavlink.url == "udpin:127.0.0.1:14542" and c.mavlink.autopilot == "px4" and not c.clock.lockstep
    # not the plant's gamma-matched 1.5: PX4's loop (0.106 N m s/rad) is too weak to fly the damping
    assert c.output.rate_gain_nm_s == (0.6, 0.6, 1.0) and CompanionConfig().output.rate_gain_nm_s == (1.5, 1.5, 1.5)


def _airframe_params() -> dict[str, float]:
    params = {}
    for line in PX4_AIRFRAME.read_text().splitlines():
        parts = line.split()
        if parts[:2] == ["param", "set-default"]:
            params[parts[2]] = float(parts[3])
    return params


def test_the_airframe_gives_px4_the_rate_gains_docs_px4_md_states():
    """The N m per rad/s of rate error PX4's rate loop applies with the shipped airframe (P only):
    MC_*RATE_P times what a normalized torque of 1 is in N m after PX4's control allocation, as
    src/lib/control_allocation/control_allocation/ControlAllocationPseudoInverse.cpp scales it
    (normalize_rpy): the mix is the pseudo-inverse of the rotors' effectiveness, its roll and pitch
    columns divided by sqrt(|col|^2 / (nonzero / 2)) (the larger of the two), yaw by its column's
    max. Roll and pitch: 1 is 2 x 0.707 x 6 N x 0.30 m = 2.546 N m, so 0.0417 x 2.546 = 0.106
    (measured through real PX4: 0.103); yaw: 4 x 6 N x 0.0158 m = 0.379 N m, 0.791 x 0.379 = 0.300
    before PX4's 2 Hz low-pass on the yaw torque (MC_YAW_TQ_CUTOFF, left at its default)."""
    p = _airframe_params()
    rotors = [(p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"], p[f"CA_ROTOR{i}_CT"], p[f"CA_ROTOR{i}_KM"]) for i in range(int(p["CA_ROTOR_COUNT"]))]
    # effectiveness rows roll, pitch, yaw (FRD, thrust along -z) per unit motor command
    effectiveness = np.array([[-ct * py for px, py, ct, km in rotors], [ct * px for px, py, ct, km in rotors],
                              [-ct * km for px, py, ct, km in rotors]])
    mix = np.linalg.pinv(effectiveness)
    nonzero = [(np.abs(mix[:, j]) > 1e-3).sum() for j in (0, 1)]
    scale_rp = max(np.sqrt((mix[:, j] ** 2).sum() / (nonzero[j] / 2)) for j in (0, 1))
    scale = np.array([scale_rp, scale_rp, mix[:, 2].max()])
    torque_per_unit = np.abs(effectiveness @ (mix / scale)).diagonal()  # N m per normalized torque
    np.testing.assert_allclose(torque_per_unit, [2.546, 2.546, 0.379], rtol=0.002)
    gains = torque_per_unit * [p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]]
    np.testing.assert_allclose(gains, [0.106, 0.106, 0.300], rtol=0.005)
    assert p["MC_ROLLRATE_I"] == p["MC_ROLLRATE_D"] == p["MC_YAWRATE_I"] == 0.0  # P only: a constant gain


@pytest.mark.process  # runs ibvs-sitl as a process
def test_the_cli_refuses_a_folder_that_is_no_px4_build(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--px4-build", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not a PX4 SITL build folder (no bin/px4 and etc/ in it" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--flight-stack", "ardupilot",
                           "--px4-build", str(_fake_build(tmp_path))], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--px4-build flies a real PX4: not with --flight-stack ardupilot" in proc.stderr


def test_the_run_can_go_into_a_private_network_namespace(monkeypatch):
    from ibvs_sitl.px4_sitl import PRIVATE_NETWORK_ENV, private_network_command

    command = private_network_command(["cases"])
    if command is None:
        return  # no unshare or no permission here: the CLI says so and stays on the host's network
    assert command[0] == "unshare" and "-n" in command
    # the same command with python itself in place of "-m ibvs_sitl.cli cases"
    inside = subprocess.run(command[:-3] + ["-c", "import socket; print(socket.if_nameindex())"], capture_output=True,
                            text=True, timeout=60)
    assert inside.returncode == 0 and inside.stdout.strip() == "[(1, 'lo')]", inside.stdout + inside.stderr  # only a loopback
    monkeypatch.setenv(PRIVATE_NETWORK_ENV, "1")
    assert private_network_command(["cases"]) is None  # already inside: never twice
