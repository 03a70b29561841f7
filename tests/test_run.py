"""The runner (`python -m vdx.run`), its logs, plot and render, on a tiny CliffWalk config (CPU).

One uninterrupted 2-seed run through the real CLI (a subprocess) is shared by the module; the
resume and divergence runs call `vdx.cli.main` in-process (same compiled programs, loaded from
the persistent compilation cache of conftest.py). Validation errors never compile anything.
"""

from __future__ import annotations

import json
import math
import os
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import run_cli, shared_once, tiny_config

from vdx import checkpoint as ckpt_lib
from vdx import logging as log_lib
from vdx import checks, cli, loop

TINY = tiny_config(seeds=2, steps=100)
STEPS = [0, 25, 50, 75, 100]


def _strip_timing(records):
    return [{k: v for k, v in r.items() if k not in log_lib.TIMING_FIELDS} for r in records]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.py"
    path.write_text(TINY)
    return str(path)


@pytest.fixture(scope="module")
def full_run(tiny, tmp_path_factory):
    """The uninterrupted 4-chunk run, through the CLI (once per session, also under xdist)."""
    def make(directory):
        workdir = os.path.join(directory, "full")
        proc = run_cli("vdx.run", "--config", tiny, "--workdir", workdir)
        return {"returncode": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr,
                "workdir": workdir}
    result = shared_once(tmp_path_factory, "vdx_run_full", make)
    return SimpleNamespace(**result), result["workdir"]


# ------------------------------------------------------------------------------ end to end
def test_cli_run_writes_workdir(full_run):
    proc, workdir = full_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("vdx.run: finished: 100 train steps (200 env steps"), last
    assert "matmul precision highest" in proc.stdout
    names = set(os.listdir(workdir))
    assert {"config.json", "metrics.jsonl", "checkpoints"} <= names
    assert any(n.startswith("events.out.tfevents") for n in names)
    # keep_checkpoints=3: the last three evaluations' checkpoints
    assert sorted(int(n) for n in os.listdir(os.path.join(workdir, "checkpoints"))) == [50, 75, 100]
    assert json.load(open(os.path.join(workdir, "config.json")))["num_seeds"] == 2


def test_metrics_jsonl_parses(full_run):
    _, workdir = full_run
    records = log_lib.read_metrics(workdir)
    assert [r["step"] for r in records] == STEPS
    assert [r["env_steps"] for r in records] == [2 * s for s in STEPS]  # num_envs = 2
    for r in records:
        for field in ("gradient_updates", "wall_seconds", "steps_per_second", "diverged/seeds",
                      "eval_success_any", "eval_success_final", "eval_return"):
            assert field in r
        assert len(r["eval_return/seeds"]) == 2
        assert r["eval_return"] == pytest.approx(np.mean(r["eval_return/seeds"]))
    last = records[-1]
    assert last["gradient_updates"] > 0 and last["diverged/seeds"] == [0, 0]
    assert math.isfinite(last["critic_loss"]) and len(last["critic_loss/seeds"]) == 2
    assert records[0]["steps_per_second"] is None and "critic_loss" not in records[0]


def test_tensorboard_events_parse(full_run):
    _, workdir = full_run
    scalars = log_lib.read_event_scalars(workdir)
    assert [s for s, _ in scalars["eval/success_any"]] == [2 * s for s in STEPS]
    records = log_lib.read_metrics(workdir)
    assert [v for _, v in scalars["eval/return"]] == pytest.approx(
        [r["eval_return"] for r in records])
    assert "train/critic_loss" in scalars


def test_resume_matches_uninterrupted(full_run, tiny, tmp_path, monkeypatch, capsys):
    """Interrupted after the 3rd evaluation (its checkpoint not yet written), a kill during a
    later save simulated, then resumed by the same command: metrics equal the uninterrupted
    run's, line for line. The background write of step 50's checkpoint is held back until the
    state has been donated to the next chunk and the interrupt has come: the interrupt completes
    it, and it holds the state of step 50 exactly."""
    import threading
    _, full_dir = full_run
    workdir = str(tmp_path / "resumed")
    argv = ["--config", tiny, "--workdir", workdir]

    from vdx import train
    original = train.Trainer.sweep_chunk
    calls = {"n": 0}
    interrupted = threading.Event()

    def interrupting(self, num_steps, **kwargs):
        fn = original(self, num_steps, **kwargs)

        def chunk(state):
            calls["n"] += 1
            if calls["n"] == 4:
                interrupted.set()
                raise KeyboardInterrupt
            return fn(state)
        return chunk

    original_write = ckpt_lib.Checkpointer._write
    held = []

    def held_write(self, step, *args):
        if step == 50:
            held.append(interrupted.wait(timeout=120))  # chunk 3 ran on the donated state
        original_write(self, step, *args)

    monkeypatch.setattr(train.Trainer, "sweep_chunk", interrupting)
    monkeypatch.setattr(ckpt_lib.Checkpointer, "_write", held_write)
    # checkpoint_every may change on resume; 50 leaves step 75's line without a checkpoint
    assert cli.main(argv + ["--config.checkpoint_every=50"], progress=False) == loop.EXIT_INTERRUPTED
    monkeypatch.undo()
    assert held == [True]
    err = capsys.readouterr().err
    assert "vdx.run: interrupted at step 75; the latest checkpoint is step 50; " in err, err
    assert [r["step"] for r in log_lib.read_metrics(workdir)] == [0, 25, 50, 75]
    ckpt_dir = os.path.join(workdir, "checkpoints")
    assert sorted(os.listdir(ckpt_dir)) == ["50"]
    # what a kill during later saves leaves behind: a tmp dir and a partially written step dir
    os.makedirs(os.path.join(ckpt_dir, "75.orbax-checkpoint-tmp-1234", "learner"))
    os.makedirs(os.path.join(ckpt_dir, "75", "learner"))
    open(os.path.join(ckpt_dir, "75", "learner", "_METADATA"), "w").write("{trunc")
    with open(os.path.join(workdir, "metrics.jsonl"), "a") as f:
        f.write('{"step": 100, "env_st')  # a torn line

    assert cli.main(argv, progress=False) == loop.EXIT_OK
    resumed = log_lib.read_metrics(workdir)
    full = log_lib.read_metrics(full_dir)
    assert [r["step"] for r in resumed] == STEPS
    assert _strip_timing(resumed) == _strip_timing(full)
    assert os.listdir(os.path.join(workdir, "checkpoints.incomplete"))  # the partial step 75
    assert resumed[-1]["wall_seconds"] >= resumed[2]["wall_seconds"]


@pytest.mark.parametrize("sent", [1, 2], ids=["once", "twice_at_once"])
def test_ctrl_c_during_a_chunk_keeps_the_chunk(full_run, tiny, tmp_path, monkeypatch, capsys,
                                               sent):
    """A SIGINT that comes while the 3rd chunk runs (checkpoint_every=100: no save due before the
    end) lets the chunk end, evaluates it and saves a checkpoint of its step, then stops with 130
    naming that checkpoint; the same command resumes from it and the metrics equal the
    uninterrupted run's, line for line (the chunk waited for is not thrown away). The same when
    the signal comes twice at once, as GNU timeout sends it (to the process, then its group):
    that is one stop request, not the second Ctrl-C that ends the process now."""
    import signal
    _, full_dir = full_run
    workdir = str(tmp_path / "stopped")
    argv = ["--config", tiny, "--workdir", workdir]

    from vdx import train
    original = train.Trainer.sweep_chunk
    calls = {"n": 0}

    def signalled(self, num_steps, **kwargs):
        fn = original(self, num_steps, **kwargs)

        def chunk(state):
            calls["n"] += 1
            if calls["n"] == 3:
                for _ in range(sent):  # the guard's handler: no KeyboardInterrupt
                    os.kill(os.getpid(), signal.SIGINT)
            return fn(state)
        return chunk

    monkeypatch.setattr(train.Trainer, "sweep_chunk", signalled)
    code = cli.main(argv + ["--config.checkpoint_every=100"], progress=False)
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == loop.EXIT_INTERRUPTED, err
    assert "vdx.run: interrupted at step 75; the latest checkpoint is step 75; " in err, err
    assert [r["step"] for r in log_lib.read_metrics(workdir)] == [0, 25, 50, 75]
    assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["75"]

    assert cli.main(argv, progress=False) == loop.EXIT_OK
    assert "resuming from the checkpoint of step 75" in capsys.readouterr().out
    resumed = log_lib.read_metrics(workdir)
    assert [r["step"] for r in resumed] == STEPS
    assert _strip_timing(resumed) == _strip_timing(log_lib.read_metrics(full_dir))


def test_checkpoint_cadence():
    """checkpoint_every (train steps) overrides checkpoint_minutes (wall clock since the last
    save); the last step always saves; both 0: every evaluation."""
    from ml_collections import ConfigDict
    due = lambda every, minutes, step, last, seconds: loop.checkpoint_due(  # noqa: E731
        ConfigDict({"num_train_steps": 100, "checkpoint_every": every,
                    "checkpoint_minutes": minutes}), step, last, seconds)
    assert due(0, 0.0, 25, 0, 0.0)  # both 0: at every evaluation
    assert not due(0, 10.0, 25, -1, 599.0) and due(0, 10.0, 25, -1, 600.0)
    assert due(0, 10.0, 100, 75, 0.0)  # the last step
    assert not due(50, 10.0, 25, -1, 1e6) and due(50, 10.0, 50, -1, 0.0)  # steps win
    assert not due(50, 0.0, 75, 50, 0.0) and due(50, 0.0, 100, 50, 0.0)


def test_default_cadence_writes_the_buffer_less_often(tiny, tmp_path, monkeypatch):
    """With the default checkpoint_minutes (10) a run shorter than that saves once, at its last
    step, instead of at each of its 4 evaluations (the TINY config of these tests saves at every
    evaluation); checkpoint_every=50 saves at 50 and 100."""
    saved = []
    original = ckpt_lib.Checkpointer.save

    def counting(self, step, *a, **k):
        saved.append(step)
        return original(self, step, *a, **k)
    monkeypatch.setattr(ckpt_lib.Checkpointer, "save", counting)
    for extra, expected in ((["--config.checkpoint_minutes=10"], [100]),
                            (["--config.checkpoint_every=50"], [50, 100]),
                            ([], [25, 50, 75, 100])):
        saved.clear()
        workdir = str(tmp_path / f"cadence{len(expected)}")
        assert cli.main(["--config", tiny, "--workdir", workdir, "--config.keep_checkpoints=9"]
                        + extra, progress=False) == loop.EXIT_OK
        assert saved == expected, extra
        assert ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints")).steps() == expected
    from vdx import config as config_lib
    default = config_lib.base_config()
    assert default.checkpoint_minutes == 10.0 and default.checkpoint_every == 0


def test_diverging_seed_is_frozen_other_finishes(full_run, tiny, tmp_path, capsys):
    _, full_dir = full_run
    workdir = str(tmp_path / "diverging")
    code = cli.main(["--config", tiny, "--workdir", workdir,
                     "--config.sweep.critic_lr=[8e-4,1e30]"], progress=False)
    out, err = capsys.readouterr()
    assert code == loop.EXIT_DIVERGED, out + err
    reports = [line for line in err.splitlines() if "diverged at step" in line]
    assert len(reports) == 1 and reports[0].startswith("seed 1 diverged at step")
    assert "critic_loss" in reports[0] or "actor_loss" in reports[0] or "parameters" in reports[0]
    final = out.strip().splitlines()[-1]
    assert final.startswith("vdx.run: finished with 1 of 2 seed(s) diverged (seed 1 at step")
    records = log_lib.read_metrics(workdir)
    assert [r["step"] for r in records] == STEPS
    last = records[-1]
    assert last["diverged/seeds"] == [0, 1] and last["seeds"] == 1
    assert math.isfinite(last["critic_loss/seeds"][0])
    assert last["eval_return"] == last["eval_return/seeds"][0]  # seed 1 out of the means
    assert last["gradient_updates/seeds"][1] < last["gradient_updates/seeds"][0]
    # seeds never interact: seed 0 (critic_lr 8e-4 = the config's) equals seed 0 of the full run
    full = log_lib.read_metrics(full_dir)
    for name in ("eval_return/seeds", "critic_loss/seeds", "q_mean/seeds"):
        assert [r[name][0] for r in records[1:]] == [r[name][0] for r in full[1:]], name


def test_plot_writes_png(full_run, tmp_path):
    from vdx import plot
    _, workdir = full_run
    out = str(tmp_path / "curves.png")
    assert plot.main([workdir, workdir, "--out", out, "--labels", "a", "b"]) == 0
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(out) > 5_000
    assert plot.main([workdir, "--metric", "eval_nope"]) == 2


def test_render_cliffwalk_strip_and_video(full_run, tmp_path, caplog):
    from vdx import render
    _, workdir = full_run
    out = render.render_run(workdir, str(tmp_path / "episode.png"), log=lambda *_: None)
    assert out == str(tmp_path / "episode.png")
    # no orbax warnings through absl (read-only CheckpointManagerOptions)
    assert [r.getMessage() for r in caplog.records if r.levelname == "WARNING"] == []
    from PIL import Image
    image = np.asarray(Image.open(out))
    assert image.ndim == 3 and image.shape[1] > image.shape[0]
    # --out FILE.mp4 is a video (never quietly a PNG); the 96x48 grid frames are enlarged
    out = render.render_run(workdir, str(tmp_path / "episode.mp4"), log=lambda *_: None)
    assert out == str(tmp_path / "episode.mp4")
    with open(out, "rb") as f:
        assert f.read(12)[4:8] == b"ftyp"  # an MP4 container
    import imageio
    with imageio.get_reader(out) as reader:
        first = reader.get_data(0)
        frames = 1 + sum(1 for _ in reader)
    assert first.shape[1] >= render.VIDEO_MIN_WIDTH and frames >= 2


def test_render_refuses_unknown_or_unavailable_format(full_run, tmp_path, capsys, monkeypatch):
    from vdx import render
    _, workdir = full_run
    assert render.main([workdir, "--out", str(tmp_path / "episode.gif")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"vdx.render: error: --out {tmp_path / 'episode.gif'}: accepted: a file name "
                   f"ending in .mp4 (a video) or .png (an image strip)")
    monkeypatch.setattr(render, "can_write_mp4", lambda: False)
    assert render.main([workdir, "--out", str(tmp_path / "episode.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"vdx.render: error: --out {tmp_path / 'episode.mp4'}: an mp4 needs the imageio-ffmpeg "
        f"package, which is not installed (pip install -e '.[video]')"), err
    assert not (tmp_path / "episode.mp4").exists() and not (tmp_path / "episode.png").exists()


def test_render_refuses_env_without_renderer(tiny, tmp_path, capsys):
    from vdx import render
    workdir = tmp_path / "pm"
    workdir.mkdir()
    cfg = cli.parse_args(["--config", tiny, "--config.env_name=PointMass"])[0]
    log_lib.write_config(str(workdir), cfg)
    assert render.main([str(workdir)]) == 2
    assert "env 'PointMass' cannot render" in capsys.readouterr().err


# ------------------------------------------------------------------------------ validation
def _error(argv, capsys) -> str:
    code = cli.main(argv, progress=False)
    out, err = capsys.readouterr()
    assert code == loop.EXIT_USAGE, out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vdx.run: error: ")
    return lines[0][len("vdx.run: error: "):]


@pytest.mark.parametrize("override, expected", [
    ("--config.num_sed=2", "unknown config field 'num_sed' (did you mean num_seeds"),
    ("--config.uvd.density_windw=5", "unknown config field 'uvd.density_windw' (did you mean "
                                     "uvd.density_window"),
    ("--config.num_seeds=abc", "config.num_seeds='abc' is invalid: accepted: a value of type int"),
    ("--config.num_seeds=0", "config.num_seeds=0 is invalid: accepted: a positive integer"),
    ("--config.replay_size=-5", "config.replay_size=-5 is invalid: accepted: a positive integer"),
    # (the tiny config's learner is td3; the bound applies to the learner that has the window)
    ("--config.learner=uvd --config.uvd.density_window=5000",
     "config.uvd.density_window=5000 is invalid: accepted: at most replay_size=2000"),
    ("--config.batch_size=100", "config.batch_size=100 is invalid: accepted: at most "
                                "min_replay_size=64"),
    ("--config.gamma=1.0", "config.gamma=1.0 is invalid: accepted: a number in (0, 1)"),
    ("--config.gamma=0.0", "config.gamma=0.0 is invalid: accepted: a number in (0, 1)"),
    ("--config.env_name=PointMas", "config.env_name='PointMas' is not an env; accepted: "),
    ("--config.env_kwargs.slp=0.1", "config.env_kwargs.slp=0.1 is invalid for env 'CliffWalk': "
                                    "accepted settings: width, height, slip"),
    ("--config.sweep.critc_lr=[1,2]", "config.sweep.critc_lr=[1.0, 2.0] is invalid: accepted "
                                      "names for learner td3: actor_lr, critic_lr"),
    ("--config.sweep.critic_lr=[1e-3]", "config.sweep.critic_lr=[0.001] is invalid: accepted: a "
                                        "list of num_seeds=2 numbers"),
    ("--config.matmul_precision=fast", "config.matmul_precision='fast' is invalid: accepted: "),
    ("--workdr=x", "Unknown command line flag 'workdr'. did you mean: workdir"),
    ("--config.uvd.reward_factor=-1", "config.uvd.reward_factor=-1.0 is invalid: accepted: a "
                                      "finite number >= 0"),
    ("--config.checkpoint_minutes=-1", "config.checkpoint_minutes=-1.0 is invalid: accepted: "
                                       "a finite number >= 0 (minutes; 0 with checkpoint_every=0: "
                                       "at every evaluation)"),
    ("--config.checkpoint_minutes=inf", "config.checkpoint_minutes=inf is invalid: accepted: a "
                                        "finite number >= 0"),
    ("--config.exploration_noise=nan", "config.exploration_noise=nan is invalid: accepted: a "
                                       "number (nan is never a valid setting)"),
    ("--config.exploration_noise=inf", "config.exploration_noise=inf is invalid: accepted: a "
                                       "finite number >= 0"),
    ("--config.actor_hidden=(0,)", "config.actor_hidden=(0,) is invalid: accepted: a tuple of "
                                   "positive layer widths"),
    ("--config.activation=relu7", "config.activation='relu7' is invalid: accepted: leaky_relu, "),
    ("--config.min_replay_size=5000", "config.min_replay_size=5000 is invalid: accepted: at most "
                                      "replay_size=2000"),
    # devices: the local devices of this process (1 CPU device in the suite; vdx/sharding.py)
    ("--config.devices=0,1", "config.devices='0,1' is invalid: this process has device ids "
                             "0..0; accepted: \"all\" (every local device), a count 1..N"),
    ("--config.devices=7", "config.devices='7' is invalid: this process has 1 device(s); "
                           "accepted: \"all\""),
    ("--config.devices=two", "config.devices='two' is invalid: accepted: \"all\" (every local "
                             "device), a count 1..N of local devices, or a list of local "
                             "device ids"),
    # sweep values are range-checked like the field they sweep
    ("--config.sweep.critic_lr=[8e-4,-1e-3]", "config.sweep.critic_lr[1]=-0.001 is invalid: "
                                              "accepted: a positive number (as "
                                              "config.critic_lr, the field it sweeps)"),
    ("--config.sweep.exploration_noise=[0.1,nan]", "config.sweep.exploration_noise[1]=nan is "
                                                   "invalid: accepted: a number (nan"),
])
def test_validation_error(tiny, tmp_path, capsys, override, expected):
    workdir = tmp_path / "never"
    message = _error(["--config", tiny, *override.split(), "--workdir", str(workdir)], capsys)
    assert message.startswith(expected), message
    assert not workdir.exists()  # nothing written, nothing compiled


def test_env_name_error_lists_names(tiny, capsys):
    message = _error(["--config", tiny, "--config.env_name=PointMas"], capsys)
    assert "PointMass" in message and "CliffWalk" in message and "did you mean PointMass" in message


BAD_CONFIG_FILES = {
    "another project's": ("import ml_collections\n\ndef get_config():\n"
                          "    return ml_collections.ConfigDict({'model': 'resnet', 'lr': 0.1})\n",
                          "get_config returned a config that is not a vdx config (its fields: lr,"
                          " model; it lacks "),
    "no get_config": ("x = 1\n", "defines no get_config(); accepted: a python file whose "
                                 "get_config(arg=None) returns a vdx config"),
    "syntax error": ("def get_config(:\n    pass\n", "bad.py:1: SyntaxError: invalid syntax; "
                                                     "accepted: a python file"),
    "import error": ("import no_such_module_xyz\n", "importing {path} raised "
                     "ModuleNotFoundError: No module named 'no_such_module_xyz' ({path}:1)"),
    "get_config raises": ("def get_config(arg=None):\n    return undefined_name\n",
                          "get_config() raised NameError: name 'undefined_name' is not defined "
                          "({path}:2)"),
    "a dict": ("def get_config(arg=None):\n    return {'a': 1}\n",
               "get_config returned a dict, not an ml_collections.ConfigDict"),
    "a mistyped field": ("from vdx import config as C\n\ndef get_config(arg=None):\n"
                         "    c = C.base_config()\n    c.num_seed = 2\n    return c\n",
                         "config.num_seed is not a vdx config field (did you mean num_seeds"),
    "an unknown variant": ("from vdx import config as C\n\ndef get_config(arg=None):\n"
                           "    return C.variant(C.base_config(), arg)\n",
                           "config variant 'smok' is not known; accepted: '', 'smoke' (did you "
                           "mean smoke?)"),
}


@pytest.mark.parametrize("case", sorted(BAD_CONFIG_FILES))
def test_bad_config_file(case, tmp_path, capsys):
    """A config file that is not a vdx config: one line naming the file and the problem."""
    source, expected = BAD_CONFIG_FILES[case]
    path = tmp_path / "bad.py"
    path.write_text(source)
    spec = str(path) + (":smok" if case == "an unknown variant" else "")
    message = _error(["--config", spec, "--workdir", str(tmp_path / "never")], capsys)
    assert message.startswith(f"--config={spec}: "), message
    assert expected.format(path=path) in message, message
    assert not (tmp_path / "never").exists()


def test_missing_config_file_and_variant(tiny, capsys):
    assert "no such config file 'nope.py'" in _error(["--config", "nope.py"], capsys)
    assert "--config is required" in _error([], capsys)


def test_memory_estimate_refuses(tiny, tmp_path, capsys):
    free, _ = checks.available_memory(__import__("jax").devices()[0])
    replay = 1_000_000_000
    seeds = int(free // (replay * 40)) + 1  # > 40 bytes per CliffWalk transition
    workdir = tmp_path / "never"
    message = _error(["--config", tiny, f"--config.replay_size={replay}",
                      f"--config.num_seeds={seeds}", "--workdir", str(workdir)], capsys)
    assert message.startswith(f"config.replay_size={replay} x config.num_seeds={seeds} needs "
                              "about "), message
    assert "of device memory" in message and "RAM available" in message
    assert not workdir.exists()


def test_checkpoint_of_other_config_refused(full_run, tiny, capsys):
    _, workdir = full_run
    message = _error(["--config", tiny, "--workdir", workdir, "--config.critic_lr=0.001"], capsys)
    assert "was written by a different config (critic_lr: 0.0008 (checkpoint) vs 0.001 (now))" \
        in message
    assert "num_train_steps" in message  # names the fields that may change


def test_resume_without_config_uses_stored_one(full_run, capsys):
    """`--workdir DIR` alone resumes with DIR/config.json (here: already complete)."""
    _, workdir = full_run
    before = log_lib.read_metrics(workdir)
    assert cli.main(["--workdir", workdir], progress=False) == loop.EXIT_OK
    assert "finished: 100 train steps" in capsys.readouterr().out
    assert log_lib.read_metrics(workdir) == before
    assert ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints")).latest_step() == 100


# ------------------------------------------------------------------------------ the workdir
def _copy_run(workdir, target) -> str:
    import shutil
    shutil.copytree(workdir, target, ignore=shutil.ignore_patterns(log_lib.LOCK_FILE))
    return str(target)


HOLD_LOCK = textwrap.dedent("""
    import sys, time
    from vdx.logging import WorkdirLock
    WorkdirLock(sys.argv[1]).acquire()
    print("locked", flush=True)
    time.sleep(120)
    """)


def test_second_process_on_workdir_is_refused(full_run, tiny, tmp_path, capsys):
    """A workdir in use by a live process is refused (one line naming it) and left untouched;
    once that process is killed (-9), its stale lock is taken over with a message."""
    import signal
    import subprocess
    import sys

    from conftest import cli_env
    _, full_dir = full_run
    workdir = _copy_run(full_dir, tmp_path / "busy")
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, workdir], stdout=subprocess.PIPE,
                              text=True, env=cli_env())
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = open(os.path.join(workdir, "metrics.jsonl"), "rb").read()
        message = _error(["--config", tiny, "--workdir", workdir], capsys)
        assert message.startswith(f"workdir {workdir} is in use by process {holder.pid} on "), message
        assert f": -c {workdir}); wait for it to finish, stop it, or choose another --workdir" \
            in message  # the holder's command line
        assert open(os.path.join(workdir, "metrics.jsonl"), "rb").read() == before
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    # the killed process's lock file is still there, naming it: taken over
    assert str(holder.pid) in open(os.path.join(workdir, log_lib.LOCK_FILE)).read()
    assert cli.main(["--workdir", workdir], progress=False) == loop.EXIT_OK
    out, err = capsys.readouterr()
    assert f"taking over the lock of process {holder.pid} on " in err, err
    assert "vdx.run: finished: 100 train steps" in out
    assert open(os.path.join(workdir, log_lib.LOCK_FILE)).read() == ""  # released


def _mount_tmpfs(path, options: str) -> None:
    """A small or read-only file system of its own at `path` (skips where mounting is not
    permitted)."""
    import subprocess
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")


@pytest.fixture
def mounts():
    import subprocess
    mounted = []
    yield mounted
    for path in mounted:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_unwritable_workdir_is_one_line(tiny, tmp_path, capsys):
    (tmp_path / "a_file").write_text("")
    workdir = tmp_path / "a_file" / "run"
    message = _error(["--config", tiny, "--workdir", str(workdir)], capsys)
    assert message.startswith(f"workdir {workdir} cannot be created (Not a directory"), message
    assert message.endswith("accepted: a directory this user can write, on a disk with free "
                            "space (--workdir DIR)")


def test_read_only_workdir_is_one_line(tiny, tmp_path, capsys, mounts):
    _mount_tmpfs(tmp_path / "ro", "ro,size=1m")
    mounts.append(tmp_path / "ro")
    workdir = tmp_path / "ro" / "run"
    message = _error(["--config", tiny, "--workdir", str(workdir)], capsys)
    assert message.startswith(f"workdir {workdir} is not writable (Read-only file system"), message


def test_full_disk_before_training_is_one_line(tiny, tmp_path, capsys):
    """The first write into the workdir fails with ENOSPC (its lock file is /dev/full): exit 2,
    one line, nothing trained."""
    workdir = tmp_path / "full"
    workdir.mkdir()
    os.symlink("/dev/full", workdir / log_lib.LOCK_FILE)
    message = _error(["--config", tiny, "--workdir", str(workdir)], capsys)
    assert message.startswith(f"the disk of workdir {workdir} is full (No space left on device"), \
        message
    assert not (workdir / "config.json").exists()


def test_disk_too_small_for_a_checkpoint(tiny, tmp_path, capsys, mounts):
    _mount_tmpfs(tmp_path / "small", "size=4m")
    mounts.append(tmp_path / "small")
    workdir = tmp_path / "small" / "run"
    message = _error(["--config", tiny, "--workdir", str(workdir),
                      "--config.replay_size=200000"], capsys)
    assert message.startswith(f"the disk of workdir {workdir} has "), message
    assert "free, but a checkpoint of this run takes about " in message
    assert "config.num_seeds=2 x config.replay_size=200000 transitions" in message


def test_full_disk_mid_run_says_what_was_saved(full_run, tiny, tmp_path, capsys, monkeypatch,
                                                mounts):
    """The disk fills up before the checkpoint of step 75: one line saying what is saved and how
    to resume (exit 4); after freeing space the same command resumes, and the metrics equal the
    uninterrupted run's."""
    _, full_dir = full_run
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "size=24m")
    mounts.append(disk)
    workdir = str(disk / "run")
    argv = ["--config", tiny, "--workdir", workdir]

    from vdx import train
    original = train.Trainer.sweep_chunk
    calls = {"n": 0}
    savers = []
    original_save = ckpt_lib.Checkpointer.save

    def recorded_save(self, *a, **k):
        savers.append(self)
        return original_save(self, *a, **k)

    def filling(self, num_steps, **kwargs):
        fn = original(self, num_steps, **kwargs)

        def chunk(state):
            calls["n"] += 1
            if calls["n"] == 3:  # leaves room for a metrics line, not for a checkpoint
                savers[-1].wait()  # the save of step 50 (in the background) written first
                st = os.statvfs(disk)
                with open(disk / "filler", "wb") as f:
                    f.write(b"\0" * (st.f_bavail * st.f_frsize - 16 * 1024))
            return fn(state)
        return chunk

    monkeypatch.setattr(train.Trainer, "sweep_chunk", filling)
    monkeypatch.setattr(ckpt_lib.Checkpointer, "save", recorded_save)
    assert cli.main(argv, progress=False) == loop.EXIT_IO
    monkeypatch.undo()
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # no orbax / tensorstore tracebacks
    # the save of step 75 fails in the background: found after the next chunk (metrics up to 75)
    # or at the save of step 100 (metrics up to 100), whichever comes first
    logged = []
    for line in open(os.path.join(workdir, "metrics.jsonl")):
        try:
            logged.append(json.loads(line)["step"])
        except ValueError:
            pass  # the line of step 100, torn by the full disk
    assert logged[-1] in (75, 100), logged
    assert lines[0] == (
        f"vdx.run: error: the disk of workdir {workdir} is full (No space left on device) while "
        f"saving the checkpoint of step 75; saved: the latest complete checkpoint is step 50 "
        f"(metrics.jsonl up to step {logged[-1]}); free some space and re-run the same command "
        f"to resume from step 50 (--workdir {workdir})")
    os.remove(disk / "filler")
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    assert _strip_timing(log_lib.read_metrics(workdir)) == _strip_timing(
        log_lib.read_metrics(full_dir))


def test_damaged_checkpoint_resumes_from_previous(full_run, tmp_path, capsys):
    """Bytes flipped (same size) in the newest checkpoint of a finished run: the runner says so,
    restores the previous one and trains the rest again, to the same metrics."""
    from test_checkpoint import _flip_byte, _largest_file
    _, full_dir = full_run
    workdir = _copy_run(full_dir, tmp_path / "damaged")
    damaged = _largest_file(os.path.join(workdir, "checkpoints", "100", "learner"))
    _flip_byte(damaged)
    assert cli.main(["--workdir", workdir], progress=False) == loop.EXIT_OK
    out, err = capsys.readouterr()
    rel = os.path.relpath(damaged, os.path.join(workdir, "checkpoints", "100"))
    assert (f"warning: checkpoint step 100 is damaged (the bytes of {rel} differ from the sha256 "
            f"written with it)") in err, err
    assert "resuming from the checkpoint of step 75" in out
    assert _strip_timing(log_lib.read_metrics(workdir)) == _strip_timing(
        log_lib.read_metrics(full_dir))


# ------------------------------------------------------------------------------ issue 17, 6-10
def test_resume_latest_keeps_config_records_resumes_eta_without_compile(
        full_run, tiny, tmp_path, monkeypatch, capsys):
    """`--resume` (and `--workdir latest`) pick the newest runs/<name>/<timestamp>; the resume
    leaves config.json as the run started and appends to resumes.jsonl; `--workdir DIR` alone
    then runs with the recorded overrides; steps/s and the ETA leave compilation out (every
    compile made 2 s slower here)."""
    import jax
    _, full_dir = full_run
    monkeypatch.chdir(tmp_path)
    older = _run_dir_with_config_only(full_dir, tmp_path / "runs" / "tiny" / "20250101-000000")
    newest = _copy_run(full_dir, tmp_path / "runs" / "tiny" / "20260101-000000")
    config_bytes = open(os.path.join(newest, "config.json"), "rb").read()
    before = len(log_lib.read_resumes(newest))  # other tests may have re-run the shared run
    assert cli.parse_args(["--config", tiny, "--workdir", "latest"])[1] == \
        os.path.join("runs", "tiny", "20260101-000000")
    assert older != newest

    original = jax.stages.Lowered.compile

    def slow_compile(self, *a, **k):
        import time
        time.sleep(2.0)
        return original(self, *a, **k)
    monkeypatch.setattr(jax.stages.Lowered, "compile", slow_compile)
    argv = ["--config", tiny, "--resume", "--config.num_train_steps=150"]
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    monkeypatch.undo()
    out = capsys.readouterr().out
    assert "resuming from the checkpoint of step 100" in out
    assert "overrides: num_train_steps=150" in out
    assert f"--workdir {os.path.join('runs', 'tiny', '20260101-000000')} (or --resume" in out
    line = next(x for x in out.splitlines() if x.startswith("step 125 "))
    eta = line.rsplit("ETA ", 1)[1]
    assert eta in ("0s", "1s"), line  # with the 4 s of compiles counted it would be >= 4 s
    assert float(line.split(" steps/s")[0].rsplit("| ", 1)[1]) > 25 / 2.0, line
    assert open(os.path.join(newest, "config.json"), "rb").read() == config_bytes
    resumes = log_lib.read_resumes(newest)
    assert len(resumes) == before + 1 and resumes[-1]["step"] == 100
    assert resumes[-1]["overrides"] == {"num_train_steps": 150}
    assert resumes[-1]["command"].startswith("python -m vdx.run --config") and "--resume" in \
        resumes[-1]["command"]
    assert [r["step"] for r in log_lib.read_metrics(newest)] == STEPS + [125, 150]
    # the run's own config plus the recorded overrides: already at its 150 steps
    assert cli.main(["--workdir", newest], progress=False) == loop.EXIT_OK
    assert "finished: 150 train steps" in capsys.readouterr().out
    assert len(log_lib.read_resumes(newest)) == before + 2
    assert not os.path.exists(os.path.join(older, "metrics.jsonl"))


def _run_dir_with_config_only(source, target) -> str:
    os.makedirs(target)
    import shutil
    shutil.copy(os.path.join(source, "config.json"), target)
    return str(target)


def test_resume_without_a_run_and_interrupt_names_resume(tiny, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    message = _error(["--config", tiny, "--resume"], capsys)
    assert "no run of config 'tiny' under runs/tiny/ to resume" in message
    assert "--config" in _error(["--workdir", "latest"], capsys)
    assert "both name the run" in _error(["--config", tiny, "--resume", "--workdir", "x"], capsys)
    hint = loop.resume_hint(os.path.join("runs", "tiny", "20260101-000000"))
    assert hint.startswith("--workdir runs/tiny/20260101-000000") and "--resume" in hint
    assert "--resume" not in loop.resume_hint("elsewhere")


def test_grid_sweep_reported_per_setting(full_run, tiny, tmp_path, capsys):
    workdir = str(tmp_path / "grid")
    argv = ["--config", tiny, "--workdir", workdir, "--config.num_train_steps=25",
            "--config.sweep.critic_lr=[1e-3,3e-4]"]
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    out = capsys.readouterr().out
    last = log_lib.read_metrics(workdir)[-1]
    for seed, label in enumerate(("critic_lr=0.001", "critic_lr=0.0003")):
        value = last["eval_return/seeds"][seed]
        assert f"vdx.run: grid setting {label} (1 seed): " in out
        shown = next(x for x in out.splitlines() if x.startswith(f"vdx.run: grid setting {label} "))
        assert f"return={value:.3g}" in shown
    assert "seed(s) of 2 grid settings: per setting above" in out.splitlines()[-1]
    from vdx import plots
    curves = plots.load_curves(workdir, "eval_return")
    assert [c.setting for c in curves] == ["critic_lr=0.001", "critic_lr=0.0003"]
    assert curves[1].mean[-1] == pytest.approx(last["eval_return/seeds"][1])


def test_dry_run_prints_overrides_and_memory(tiny, tmp_path, capsys):
    workdir = str(tmp_path / "dry")
    assert cli.main(["--config", tiny, "--workdir", workdir, "--dry-run",
                     "--config.critic_lr=0.001"], progress=False) == loop.EXIT_OK
    out = capsys.readouterr().out
    assert "overrides: critic_lr=0.001" in out
    assert "  critic_lr = 0.001" in out  # the resolved config
    assert "memory: train state" in out and "nothing trained" in out
    assert not os.path.exists(workdir)


def test_config_by_name_nearest_name_and_list(capsys):
    config, _, source = cli.parse_args(["--config", "pointmass_uvd:smoke", "--workdir", "w"])
    assert config.env_name == "PointMass" and config.learner == "uvd"
    assert source == "pointmass_uvd:smoke"
    message = _error(["--config", "pointmass_uvdd"], capsys)
    assert "did you mean pointmass_uvd" in message and "python -m vdx.run --list" in message
    proc = run_cli("vdx.run", "--list")
    assert proc.returncode == 0, proc.stderr
    lines = [x.strip() for x in proc.stdout.splitlines()]
    assert "pointmass_uvd" in lines and "cliffwalk_her" in lines
    assert "CliffWalk" in lines and "PointMass" in lines
    assert "Failed to import" not in proc.stdout + proc.stderr


def test_wandb_settings_are_config_fields(tiny):
    config, _, _ = cli.parse_args(["--config", tiny, "--workdir", "w", "--config.wandb_project=p",
                                   "--config.wandb_entity=lab", "--config.wandb_group=fig2",
                                   "--config.wandb_tags=('a','b')"])
    assert log_lib.wandb_settings(config) == {"project": "p", "entity": "lab", "group": "fig2",
                                              "tags": ["a", "b"], "name": "tiny"}
    default = log_lib.wandb_settings(cli.parse_args(["--config", tiny, "--workdir", "w"])[0])
    assert default == {"project": "vdx", "entity": None, "group": None, "tags": None,
                       "name": "tiny"}


def test_wandb_init_gets_the_settings(tiny, tmp_path, monkeypatch):
    """The runner's wandb.init call carries the config's project, entity, group and tags."""
    import importlib.machinery
    import sys
    import types
    calls = []
    fake = types.ModuleType("wandb")
    fake.__spec__ = importlib.machinery.ModuleSpec("wandb", None)
    fake.util = types.SimpleNamespace(generate_id=lambda: "id123")
    fake.init = lambda **kwargs: calls.append(kwargs) or types.SimpleNamespace()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    config, _, _ = cli.parse_args(["--config", tiny, "--workdir", "w", "--config.wandb=True",
                                   "--config.wandb_project=uvd-paper", "--config.wandb_group=g",
                                   "--config.wandb_tags=('x',)"])
    log_lib._start_wandb(str(tmp_path), config, print)
    assert len(calls) == 1
    assert {k: calls[0][k] for k in ("project", "entity", "group", "tags", "id")} == \
        {"project": "uvd-paper", "entity": None, "group": "g", "tags": ["x"], "id": "id123"}
