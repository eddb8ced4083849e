"""The one-process kernel compile that ``realm launch`` runs before it starts the robots."""

from __future__ import annotations

import subprocess
import sys


def test_the_kernel_warm_up_compiles_every_robot_kernel_in_its_own_process() -> None:
    done = subprocess.run([sys.executable, "-m", "agents.warm", "--map"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
