"""Every experiment config in experiments/ loads (full and smoke) and its smoke variant trains to
completion through the CLI. Parametrised over the folder: a new config is covered as it lands."""

from __future__ import annotations

import glob
import os

import pytest
from conftest import REPO, run_cli

from vdx import logging as log_lib
from vdx import checks, cli, train

CONFIGS = sorted(os.path.relpath(p, REPO)
                 for p in glob.glob(os.path.join(REPO, "experiments", "*.py"))
                 if not os.path.basename(p).startswith("_"))


def _env_name(path: str) -> str:
    return cli.parse_args(["--config", os.path.join(REPO, path)])[0].env_name


# Smoke runs that repeat a code path the CI command already trains run outside it (the suite's
# 30-minute budget on 2 cores; -m heavy runs them): halfcheetah_vdi trains in CI; the td3 expert,
# bc and gail configs on HalfCheetah (their learners are trained in CI on the point mass); and the
# Fetch variants that differ from fetch_push_* and fetch_slide_* only in env_kwargs (small goal,
# action noise), which test_config_loads_and_validates still builds (the 12 Fetch smoke runs took
# about 1,100 s of the suite on this 2-core machine, 2026-12-24).
HEAVY_SMOKE = ("halfcheetah_bc.py", "halfcheetah_expert.py", "halfcheetah_gail.py",
               *(f"fetch_{task}_{learner}.py" for task in ("push_small_goal", "slide_noise")
                 for learner in ("her", "td3", "uvd")))


def _smoke_marks(path: str) -> list:
    """MJX smoke runs take ~1-4 min each on a 2-core CPU (compilation): marked slow, still run by
    the CI command (deselect with -m "not slow"). Humanoid's take longer (its MJX step compiles
    for minutes): marked heavy, outside the CI command; run them with -m heavy."""
    env = _env_name(path)
    if env.startswith("Humanoid") or os.path.basename(path) in HEAVY_SMOKE:
        return [pytest.mark.heavy]
    if env.startswith(("Fetch", "HalfCheetah", "Hopper", "Walker2d", "Ant")):
        return [pytest.mark.slow]
    return []


SMOKE = [pytest.param(p, marks=_smoke_marks(p)) for p in CONFIGS]


@pytest.mark.parametrize("path", CONFIGS)
@pytest.mark.parametrize("variant", ["", "smoke"])
def test_config_loads_and_validates(path, variant):
    spec = os.path.join(REPO, path) + (f":{variant}" if variant else "")
    config, workdir, _ = cli.parse_args(["--config", spec])
    train.validate(config)
    assert config.name, f"{path} sets no config.name"
    assert workdir.startswith(os.path.join("runs", config.name) + os.sep)
    assert config.is_locked
    checks.make_env(config)  # the env exists and accepts env_kwargs


def _first_of_its_env(path: str) -> bool:
    return next(p for p in CONFIGS if _env_name(p) == _env_name(path)) == path


@pytest.mark.parametrize("path", SMOKE)
def test_smoke_variant_trains(path, tmp_path):
    workdir = str(tmp_path / "run")
    # fast_compile: XLA:CPU optimisation off (compiles ~3x faster); this checks that the config
    # trains end to end, not how fast
    # Humanoid's smoke runs take 5-9 minutes on a 2-core CPU (heavy, outside the CI command);
    # halfcheetah_vdi's took 131 s alone and over 300 s beside the other xdist worker (2026-12-20)
    timeout = 900 if _env_name(path).startswith("Humanoid") else 600
    proc = run_cli("vdx.run", "--config", f"{path}:smoke", "--workdir", workdir, timeout=timeout,
                   fast_compile=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    config = log_lib.read_config(workdir)
    records = log_lib.read_metrics(workdir)
    assert records[-1]["step"] == config.num_train_steps
    assert records[-1]["seeds"] == config.num_seeds  # no seed diverged
    assert "vdx.run: finished:" in proc.stdout
    if _first_of_its_env(path):  # vdx.render, once per env: a strip / video, or a clear refusal
        # 30 steps: a 1000-step locomotion episode takes minutes to render on a CPU
        rendered = run_cli("vdx.render", workdir, "--out", str(tmp_path / "episode.mp4"),
                           "--max-steps", "30")
        if config.env_name == "CliffWalk":  # always renders (an image strip)
            assert rendered.returncode == 0, rendered.stderr[-3000:]
        if rendered.returncode == 0:
            out = rendered.stdout.strip().splitlines()[-1]
            assert os.path.getsize(out) > 1000 and out.startswith(str(tmp_path))
        else:
            assert rendered.returncode == 2, rendered.stderr[-3000:]
            assert "cannot render" in rendered.stderr or "failed to render" in rendered.stderr
