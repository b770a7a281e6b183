"""The hand-written stubs match the compiled module."""

import subprocess
import sys


def test_stubtest():
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "photoform"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
