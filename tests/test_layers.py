"""The layers of docs/design.md hold by contract: `lint-imports` (import-linter, the contracts in
pyproject.toml) passes on the tree and fails on a copy of it with one upward import added, at
module level or inside a function (a function-level import hides a cycle from Python, not from
the contract)."""

import os
import shutil
import subprocess
import sys

import pytest
from conftest import REPO

LINT_IMPORTS = os.path.join(os.path.dirname(sys.executable), "lint-imports")


def lint_imports(root: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": root}
    return subprocess.run([LINT_IMPORTS, "--config", os.path.join(root, "pyproject.toml"),
                           "--no-cache"], cwd=root, env=env, capture_output=True, text=True,
                          timeout=300)


def copy_tree(tmp_path) -> str:
    root = str(tmp_path / "repo")
    for name in ("vdx", "envs"):
        shutil.copytree(os.path.join(REPO, name), os.path.join(root, name),
                        ignore=shutil.ignore_patterns("__pycache__", "assets"))
    shutil.copy(os.path.join(REPO, "pyproject.toml"), root)
    return root


def test_the_tree_keeps_its_contracts():
    proc = lint_imports(REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "BROKEN" not in proc.stdout and "Contracts: 3 kept, 0 broken." in proc.stdout


@pytest.mark.parametrize("where", ["module", "function"])
def test_an_upward_import_breaks_the_layers(tmp_path, where):
    """The schema (core) importing the trainer, as config.py did inside functions before."""
    root = copy_tree(tmp_path)
    path = os.path.join(root, "vdx", "config.py")
    with open(path, "a") as f:
        if where == "module":
            f.write("\nfrom vdx import train  # an upward import\n")
        else:
            f.write("\n\ndef _learners():\n    from vdx import train  # an upward import\n"
                    "    return train.agents.LEARNERS\n")
    proc = lint_imports(root)
    assert proc.returncode != 0
    assert "vdx layers: tools > runner > trainer > agents > core BROKEN" in proc.stdout
    assert "vdx.config -> vdx.train" in proc.stdout, proc.stdout[-3000:]


def test_envs_importing_vdx_breaks_the_contract(tmp_path):
    root = copy_tree(tmp_path)
    with open(os.path.join(root, "envs", "core.py"), "a") as f:
        f.write("\nfrom vdx import config  # the env API reaching up\n")
    proc = lint_imports(root)
    assert proc.returncode != 0
    assert "envs sit below vdx (the env API knows no trainer) BROKEN" in proc.stdout
