"""A new user's first hour on the command line (issue 26): a Ctrl-C during the first compile is one
line and status 130, the cheap checks come before every expensive phase and each phase says what
it is doing, and the listing survives a reader that stops early."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO, cli_env


def test_list_into_head_exits_0_without_a_traceback():
    proc = subprocess.run(["bash", "-c", "set -o pipefail; "
                           f"{sys.executable} -m vdx.run --list | head -3"],
                          cwd=REPO, env=cli_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert len(proc.stdout.splitlines()) == 3
