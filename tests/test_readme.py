"""Every command of README.md's ```bash blocks runs, verbatim and in the order written.

The mechanism (documented in the README's "Set up"): the commands run with bash in a scratch
directory holding a link to `experiments/`, with `python` the interpreter running the tests, the
repository importable, JAX on the CPU and XLA:CPU optimisation off (conftest.FAST_COMPILE, as the
experiments' smoke runs: they share the compilation cache). One substitution:
`--config experiments/<name>.py` (with or without `:smoke`) becomes
`--config experiments/<name>.py:smoke --config.num_train_steps=100` (same experiment, tiny
networks, one chunk of the smoke variant's 100-step evaluation interval: the compiled programs
are those of the smoke variant, shared through the compilation cache). Not run: the parts of a line that create or activate a virtualenv, `pip
install`, run the lint checks (`ruff check`, `lint-imports`) or pytest; the README's test-suite command is instead checked to be what `.ci/run`
runs. Inline commands in the prose (GPU, benchmarks) are not code blocks and are not run.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest
from conftest import REPO, cli_env

README = os.path.join(REPO, "README.md")
SMOKE = re.compile(r"(--config[ =]experiments/\w+\.py)(?::smoke)?(?=[\s'\"]|$)")
TINY = ":smoke --config.num_train_steps=100"
NOT_RUN = re.compile(r"^(python3? -m venv |\. \.venv/bin/activate$|pip install |ruff check |"
                     r"lint-imports$|(\w+=\S+ )*python3? -m pytest )")


def bash_blocks(text: str) -> list[list[str]]:
    """The command lines of each ```bash block (comments and blank lines dropped)."""
    blocks = re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M)
    return [[line.strip() for line in block.splitlines()
             if line.strip() and not line.strip().startswith("#")] for block in blocks]


def runnable(line: str) -> str | None:
    """`line` as the test runs it: the skipped parts of an && chain dropped, configs as smoke."""
    parts = [p.strip() for p in line.split(" && ")]
    kept = [p for p in parts if not NOT_RUN.match(p)]
    if not kept:
        return None
    return SMOKE.sub(lambda m: m.group(1) + TINY, " && ".join(kept))


def test_parsing_finds_every_command():
    blocks = bash_blocks(open(README).read())
    lines = [line for block in blocks for line in block]
    assert len(blocks) >= 4 and len(lines) >= 15
    assert all(("vdx." in line) or ("pytest" in line) for line in lines), lines
    assert runnable("python3 -m venv .venv && . .venv/bin/activate && pip install -e . && "
                    "JAX_PLATFORMS=cpu python -m vdx.run --config experiments/a_b.py") == \
        "JAX_PLATFORMS=cpu python -m vdx.run --config experiments/a_b.py" + TINY
    assert runnable("python -m vdx.run --config experiments/a.py:smoke --workdir x") == \
        "python -m vdx.run --config experiments/a.py" + TINY + " --workdir x"
    assert runnable("JAX_PLATFORMS=cpu python -m pytest -m reproduction tests/t.py   # 1 h") is None
    assert runnable("pip install -e '.[test]' && ruff check . && lint-imports && "
                    "JAX_PLATFORMS=cpu python -m pytest -q tests") is None  # (CI's lint checks)


def test_readme_test_command_is_what_ci_runs():
    """The README's install-and-test command, part by part, is what .ci/run runs."""
    ci = [line.strip() for line in open(os.path.join(REPO, ".ci", "run"))]
    setup = [line for block in bash_blocks(open(README).read()) for line in block
             if "pytest -n 2" in line]
    assert len(setup) == 1, setup
    for part in setup[0].split(" && "):
        assert part in ci or part.replace("pip install", "python -m pip install") in ci or \
            any(line.endswith(part) for line in ci), part


@pytest.mark.slow
def test_readme_commands_run_in_order(tmp_path):
    os.symlink(os.path.join(REPO, "experiments"), tmp_path / "experiments")
    env = cli_env(fast_compile=True)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    commands = [c for block in bash_blocks(open(README).read()) for line in block
                if (c := runnable(line)) is not None]
    timings, outputs = [], {}
    for command in commands:
        t0 = time.time()
        proc = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env, text=True,
                              capture_output=True, timeout=400)
        timings.append((time.time() - t0, command))
        assert proc.returncode == 0, (f"README command failed ({proc.returncode}): {command}\n"
                                      f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
        if "vdx.run --list" in command:
            assert "pointmass_uvd" in proc.stdout and "CliffWalk" in proc.stdout, command
        elif "--dry-run" in command:
            assert "nothing trained" in proc.stdout, command
            if "--config.critic_lr" in command:
                assert "overrides: critic_lr" in proc.stdout, command
            if "--config.devices" in command or "num_seeds" in command:
                assert "device(s)" in proc.stdout, command  # the per-device memory estimate
        elif "vdx.run" in command:
            assert "vdx.run: finished:" in proc.stdout, command
        if "vdx.demos" not in command:  # (vdx/demos.py imports envs itself)
            assert "Failed to import" not in proc.stdout + proc.stderr, command
        outputs.setdefault(command, []).append(proc.stdout + proc.stderr)
    print("\n".join(f"{t:6.1f} s  {c}" for t, c in timings))
    # what the commands say they write
    resumed = outputs[f"python -m vdx.run --config experiments/pointmass_uvd.py{TINY} "
                      f"--workdir runs/pm_uvd"]
    assert len(resumed) == 2 and "resuming from the checkpoint of step 100" in resumed[1]
    latest = outputs[f"python -m vdx.run --config experiments/fetch_push_uvd.py{TINY} --resume"]
    assert "resuming from the checkpoint of step 100" in latest[0]
    with open(tmp_path / "curves.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with open(tmp_path / "episode.mp4", "rb") as f:
        assert f.read(12)[4:8] == b"ftyp"
    assert os.path.getsize(tmp_path / "pm_demos.npz") > 1000
    for run in ("pm_uvd", "pm_her", "cw_smoke"):
        assert os.path.isfile(tmp_path / "runs" / run / "metrics.jsonl"), run
