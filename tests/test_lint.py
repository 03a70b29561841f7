"""ruff with the rule set of pyproject.toml (`[tool.ruff]`): the tree passes, and a file with an
unused import and the whitespace a format check would catch does not."""

import json
import os
import subprocess
import sys

from conftest import REPO

RUFF = os.path.join(os.path.dirname(sys.executable), "ruff")


def ruff_check(*paths: str) -> subprocess.CompletedProcess:
    return subprocess.run([RUFF, "check", "--config", os.path.join(REPO, "pyproject.toml"),
                           "--output-format", "json", "--no-cache", *paths], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


def test_the_tree_is_clean_under_ruff():
    proc = ruff_check(".")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert json.loads(proc.stdout) == []


def test_ruff_refuses_an_unused_import_and_bad_whitespace(tmp_path):
    path = tmp_path / "bad.py"
    path.write_text("import os\nx=1\ndef f( a ):\n    return a\n")
    proc = ruff_check(str(path))
    assert proc.returncode == 1
    found = {(d["code"], d["location"]["row"]) for d in json.loads(proc.stdout)}
    assert found == {("F401", 1), ("E225", 2), ("E302", 3), ("E201", 3), ("E202", 3)}, found
