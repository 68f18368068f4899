"""The leftover-children check, run on a small test file in a pytest of its own."""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.process


def test_a_test_that_leaves_a_child_running_fails_and_the_child_is_killed(tmp_path):
    (tmp_path / "conftest.py").write_text("from tests.leftover_children import pytest_runtest_call, "
                                          "pytest_runtest_setup, pytest_runtest_teardown  # noqa: F401\n")
    (tmp_path / "test_leaky.py").write_text(textwrap.dedent("""
        import subprocess, sys, pytest

        @pytest.fixture(scope="module")
        def server():
            proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
            yield proc
            proc.kill(); proc.wait()

        def test_uses_the_module_fixture(server):
            assert server.poll() is None

        def test_uses_it_again(server):  # the fixture's child may live on between its tests
            assert server.poll() is None

        def test_leaves_one():
            subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])

        def test_cleans_up():
            subprocess.run([sys.executable, "-c", "pass"], check=True)
    """))
    from tests.conftest import ROOT

    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_leaky.py")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    out = proc.stdout
    assert proc.returncode == 1, out
    assert "ERROR at teardown of test_leaves_one" in out and "left child processes running" in out, out
    assert "4 passed, 1 error" in out, out
    leftover = subprocess.run(["pgrep", "-f", "time.sleep\\(60\\)"], capture_output=True, text=True).stdout.split()
    assert leftover == [], leftover
