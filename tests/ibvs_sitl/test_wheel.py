"""The package as a user installs it: a built wheel in a fresh virtual environment, run from an empty folder.

The sdist and the wheel are built from this tree with ``python -m build`` (the sdist first, the
wheel from the sdist, so both must hold ``configs/``). The fresh environment gets the wheel
with ``--no-deps``; its dependencies come from the test environment's site-packages through a
``.pth`` line (no package index needed, and no editable finder: ``.pth`` files of an added
folder are not read), so every ``companion``, ``sitl_plant`` and ``ibvs_sitl`` module is the
installed copy.
"""

import json
import os
import subprocess
import sys
import sysconfig
import tarfile
import venv
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.process


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    dist = tmp_path_factory.mktemp("dist")
    build = subprocess.run([sys.executable, "-m", "build", "--outdir", str(dist), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (wheel,) = dist.glob("*.whl")
    (sdist,) = dist.glob("*.tar.gz")
    env_dir = tmp_path_factory.mktemp("venv")
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                         capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    (Path(purelib) / "test-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return {"bin": env_dir / "bin", "python": python, "wheel": wheel, "sdist": sdist, "env": env_dir}


def _run(installed, cwd, *args, timeout=300):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{installed['bin']}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_wheel_and_sdist_carry_the_configs_and_the_license(installed):
    names = zipfile.ZipFile(installed["wheel"]).namelist()
    assert "ibvs_sitl/configs/cases/case1.toml" in names and "ibvs_sitl/configs/sitl/plant.toml" in names
    assert "ibvs_sitl/configs/systemd/ibvs-companion.service" in names
    assert "ibvs_sitl/configs/px4/22100_ibvs_plus" in names  # the PX4 airframe of docs/px4.md
    assert any(n.endswith("licenses/LICENSE") for n in names)
    members = tarfile.open(installed["sdist"]).getnames()
    assert any(m.endswith("configs/cases/case6.toml") for m in members) and any(m.endswith("/LICENSE") for m in members)


def test_the_installed_modules_are_the_wheels(installed, tmp_path):
    proc = _run(installed, tmp_path, str(installed["python"]), "-c",
                "import companion, sitl_plant, ibvs_sitl; print(companion.__file__, sitl_plant.__file__, ibvs_sitl.__file__)")
    assert proc.returncode == 0, proc.stderr
    assert all(Path(p).is_relative_to(installed["env"]) for p in proc.stdout.split())


def test_every_command_says_its_version(installed, tmp_path):
    for command in ("ibvs-sitl", "sitl-plant", "ibvs-companion"):
        proc = _run(installed, tmp_path, command, "--version")
        assert proc.returncode == 0 and proc.stdout.strip() == f"{command} 0.2.0", proc.stdout + proc.stderr


def test_cases_and_init_from_an_empty_folder(installed, tmp_path):
    proc = _run(installed, tmp_path, "ibvs-sitl", "cases")
    assert proc.returncode == 0, proc.stderr
    names = [line.split()[0] for line in proc.stdout.splitlines()]
    assert {"case1", "case6", "case7", "case1-level"} <= set(names)
    proc = _run(installed, tmp_path, "ibvs-sitl", "init", "mine")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "mine" / "cases" / "case1.toml").is_file() and (tmp_path / "mine" / "sitl" / "companion.toml").is_file()
    assert _run(installed, tmp_path, "ibvs-sitl", "init", "mine").returncode == 2  # never overwrites


def test_two_process_run_named_case_in_process_and_batch_from_an_empty_folder(installed, tmp_path):
    proc = _run(installed, tmp_path, "ibvs-sitl", "run", "--json", "--duration", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["case"] == "case1" and summary["sim_time_s"] >= 1.9
    assert Path(summary["run_folder"]).is_relative_to(tmp_path / "runs")
    proc = _run(installed, tmp_path, "ibvs-sitl", "run", "case6", "--in-process", "--duration", "2", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["case"] == "case6"
    proc = _run(installed, tmp_path, "ibvs-sitl", "batch", "case1", "--duration", "2", "--out", "my-batch")
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = (tmp_path / "my-batch" / "reproduction.md").read_text()
    assert "| case1 |" in report and (tmp_path / "my-batch" / "figures" / "case1.png").is_file()
    assert "body-rate setpoints at 250 Hz" in report
    assert sorted(p.name for p in tmp_path.iterdir()) == ["my-batch", "runs"]  # nothing else written
