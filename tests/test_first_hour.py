"""A new user's first hour on the command line (issue 26): a Ctrl-C during the first compile is one
line and status 130, the cheap checks come before every expensive phase and each phase says what
it is doing, and the listing survives a reader that stops early."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO, cli_env, tiny_config
from vdx import brax_ppo, checks, cli, console, demos, interrupt, loop, plot, render, train
from vdx import logging as log_lib


def test_list_into_head_exits_0_without_a_traceback():
    proc = subprocess.run(["bash", "-c", "set -o pipefail; "
                           f"{sys.executable} -m vdx.run --list | head -3"],
                          cwd=REPO, env=cli_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert len(proc.stdout.splitlines()) == 3


def _cli_without_cache() -> dict:
    """A CLI subprocess's environment that compiles for real (no persistent cache), so that a
    compile lasts long enough to be interrupted."""
    env = cli_env()
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    return env


def test_ctrl_c_during_the_first_compile_is_one_line_and_130(tmp_path):
    """SIGINT during the first compile (pointmass_vdi's state normalisation rollouts, before the
    training loop): status 130 and exactly one line on stderr (it was a 52-line compiler
    traceback and a Segmentation fault), naming the phase and that a re-run starts over; the
    workdir's lock is released."""
    workdir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "vdx.run", "--config", "pointmass_vdi:smoke",
                             "--workdir", str(workdir)], cwd=REPO, env=_cli_without_cache(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if line.startswith("... "):  # the first phase
                break
        assert seen and "fitting the state normalisation" in seen[-1], "".join(seen)
        time.sleep(0.3)  # inside its compile (seconds long without the cache)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vdx.run: interrupted while "), lines  # in a phase
    assert lines[0].endswith(f"at step 0; no checkpoint was written yet; re-run the same "
                             f"command with --workdir {workdir} to start over from step 0")
    assert (workdir / "vdx.lock").read_text() == ""  # released


# A train chunk as the loop runs it: a guarded run, a deferred block around a native call that
# lasts ITERATIONS matmuls (compiled before the block), and what the main thread saw afterwards.
_CHUNK_SCRIPT = """
import sys
import jax, jax.numpy as jnp
from vdx import interrupt
iterations = int(sys.argv[1])
chunk = jax.jit(lambda x: jax.lax.fori_loop(0, iterations, lambda i, y: jnp.tanh(y @ y), x))
x = jnp.full((512, 512), 0.01)
chunk = chunk.lower(x).compile()
with interrupt.Guard(lambda phase: f"vdx.run: interrupted while {phase}") as guard:
    try:
        with guard.deferred(lambda again: f"vdx.run: stopping when the chunk ends; {again} again",
                            "training to step 9"):
            print("chunk", flush=True)
            chunk(x).block_until_ready()
            print("chunk ended", flush=True)
        print(f"stop requested: {guard.stop_requested}", flush=True)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", flush=True)
"""


def _chunk(iterations: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _CHUNK_SCRIPT, str(iterations)], cwd=REPO,
                            env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline() == "chunk\n", proc.stderr.read()
    time.sleep(0.3)  # inside the native call
    return proc


@pytest.mark.parametrize("signum, again", [(signal.SIGINT, "Ctrl-C"), (signal.SIGTERM, "SIGTERM")])
def test_ctrl_c_during_a_train_chunk_says_at_once_that_it_stops_when_the_chunk_ends(signum, again):
    """The first SIGINT (or SIGTERM) during a train chunk (a native call of minutes on a CPU)
    prints the notice at once, naming the signal to send again, while the chunk still runs; the
    chunk ends normally (no KeyboardInterrupt inside it, so its result is kept) and the guard's
    `stop_requested` tells the loop to save that step and stop."""
    proc = _chunk(1_000)  # seconds
    try:
        proc.send_signal(signum)
        assert proc.stderr.readline() == f"vdx.run: stopping when the chunk ends; {again} again\n"
        assert proc.poll() is None  # the notice came while the chunk ran
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert out == "chunk ended\nstop requested: True\n" and err == "", (out, err)


def test_a_second_ctrl_c_during_a_train_chunk_stops_at_once_with_status_130():
    """A second SIGINT (as a person's second Ctrl-C, not sooner than `SAME_SIGNAL_S` after the
    first: one sooner is the first again, as GNU timeout sends it) ends the process at once (the
    chunk would run for minutes) with status 130 and the interrupted line naming the phase."""
    proc = _chunk(1_000_000)  # many minutes
    try:
        proc.send_signal(signal.SIGINT)
        assert proc.stderr.readline() == "vdx.run: stopping when the chunk ends; Ctrl-C again\n"
        time.sleep(interrupt.SAME_SIGNAL_S + 0.25)
        t0 = time.time()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert time.time() - t0 < 30
    assert proc.returncode == 130, err
    assert out == "" and err == "vdx.run: interrupted while training to step 9\n", (out, err)


def _refused(argv, capsys) -> tuple[str, str]:
    """(stdout, the one error line) of a command the runner refuses."""
    assert cli.main(argv, progress=False) == loop.EXIT_USAGE
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vdx.run: error: "), err
    return out, lines[0]


def test_cheap_checks_come_before_every_slow_phase(tmp_path, capsys):
    """A bad --workdir, a missing demonstration file and a bad config value are refused before
    any phase line (`... `): nothing slow ran, and nothing is left behind."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    out, line = _refused(["--config", "pointmass_vdi:smoke", "--workdir", str(blocker / "run")],
                         capsys)
    assert "cannot be created" in line and "... " not in out, out
    out, line = _refused(["--config", "pointmass_vdi:smoke", "--workdir", str(tmp_path / "r"),
                          f"--config.demos.path={tmp_path / 'none.npz'}"], capsys)
    assert "config.demos.path=" in line and "... " not in out and "workdir" not in out, out
    assert not (tmp_path / "r").exists()
    out, line = _refused(["--config", "pointmass_vdi:smoke", "--workdir", str(tmp_path / "r"),
                          "--config.critic_lr=-1"], capsys)
    assert "config.critic_lr" in line and out == "", out
    # a check that needs the learner (its shapes) removes the workdir it created
    out, line = _refused(["--config", "pointmass_vdi:smoke", "--workdir", str(tmp_path / "r"),
                          "--config.replay_size=100000000000"], capsys)
    assert "config.replay_size" in line and not (tmp_path / "r").exists()


def test_phase_lines_in_order(tmp_path, capsys):
    """Each slow phase says what it is doing, after the header and the workdir, in the order
    they run: the learner's demonstrations and normalisation, the train state, the evaluation's
    compile and first run, the train step's compile."""
    workdir = tmp_path / "run"
    argv = ["--config", "pointmass_vdi:smoke", "--workdir", str(workdir),
            "--config.num_train_steps=100"]
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    lines = capsys.readouterr().out.splitlines()
    starts = ["vdx.run: pointmass_vdi | env PointMass | learner vdi", "overrides: ",
              "workdir: ", "... loading the demonstrations demos/pointmass_path.npz, fitting the "
              "state normalisation on them and 2 episodes of fresh policies (compiles the env)",
              "memory: ", "... initialising the train state of 1 seed(s)",
              "... compiling the evaluation (4 episodes per seed)",
              "... running the first evaluation", "step 0 ",
              "... compiling the train step (a chunk of 100 train steps)", "step 100 ",
              "vdx.run: finished: "]
    assert len(lines) == len(starts), lines
    for line, start in zip(lines, starts):
        assert line.startswith(start), (line, start)
    # what imitation learned (PointMass's path has no reward: the distance to the demonstrations)
    assert " demo_distance=" in lines[-1] and "return=" not in lines[-1], lines[-1]
    # the same command again: resumes from the final checkpoint, compiles nothing it does not run
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    again = capsys.readouterr().out
    assert "resuming from the checkpoint of step 100" in again and "... compiling" not in again


def test_rerun_after_an_interrupt_without_checkpoint_says_it_starts_over(tmp_path, capsys,
                                                                          monkeypatch):
    """A run interrupted before its first checkpoint, then the same command: it says it starts
    over from step 0 and drops the earlier attempt's lines (not "written after the checkpoint")."""
    config = tmp_path / "tiny.py"
    config.write_text(tiny_config(seeds=1, steps=50))
    argv = ["--config", str(config), "--workdir", str(tmp_path / "run"),
            "--config.checkpoint_every=50"]

    def interrupted(self, num_steps, **kwargs):
        def chunk(state):
            raise KeyboardInterrupt
        return chunk

    monkeypatch.setattr(train.Trainer, "sweep_chunk", interrupted)
    assert cli.main(argv, progress=False) == loop.EXIT_INTERRUPTED
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert "no checkpoint was written yet; re-run the same command with --workdir " in err
    assert err.strip().endswith("to start over from step 0"), err
    assert len(log_lib.read_metrics(str(tmp_path / "run"))) == 1  # step 0's evaluation
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    out = capsys.readouterr().out
    assert "no checkpoint in the workdir yet: starting over from step 0" in out
    assert "dropped 1 line(s) of metrics.jsonl of the attempt that wrote no checkpoint" in out
    assert [r["step"] for r in log_lib.read_metrics(str(tmp_path / "run"))] == [0, 25, 50]


def test_imitation_summary_shows_what_was_learned():
    """The headline (final summary, progress bar, grid lines) of an imitation record is the
    return over the demonstrations' return where the env has a reward, else the distance to the
    demonstrated states, never the return of an env without reward (0)."""
    hc = {"eval_return": 120.0, "eval_demo_distance": 1.5, "eval_normalized_return": 0.25}
    pm = {"eval_return": 0.0, "eval_demo_distance": 0.04}
    rl = {"eval_return": -3.0, "eval_success_any": 0.5, "eval_success_final": 0.25}
    assert console.headline(hc) == "normalized_return=0.25"
    assert console.headline(pm) == "demo_distance=0.04"
    assert console.headline(rl) == "success_any=0.5 success_final=0.25 return=-3"


def test_grid_step_lines_are_per_setting():
    """With grid settings the step line averages nothing across them: each setting's own line
    follows (the means of its seeds)."""
    rec = {"step": 100, "env_steps": 400, "eval_return": 2.0, "eval_return/seeds": [1.0, 3.0],
           "critic_loss": 0.5, "diverged/seeds": [0, 0], "steps_per_second": 10.0}
    groups = [("critic_lr=0.001", [0]), ("critic_lr=0.0003", [1])]
    line = console.eval_line(rec, None, groups)
    assert line == "step 100 | env_steps 400 | 2 grid settings, per setting below | 10.0 steps/s"
    assert console.group_lines(rec, groups) == ["  setting critic_lr=0.001 (1 seed): return=1",
                                                "  setting critic_lr=0.0003 (1 seed): return=3"]
    assert "eval_return 2" in console.eval_line(rec)  # one setting: the mean over the seeds


def test_resume_sees_a_run_still_compiling(tmp_path, capsys, monkeypatch):
    """While a run is in its slow phases (here: making the learner), `--resume` finds it and is
    refused, naming the process, instead of "no run to resume"."""
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "tiny.py"
    config.write_text(tiny_config(seeds=1, steps=50))
    seen = {}
    make_train = train.make_train

    def while_compiling(config_, env=None):
        seen["status"] = cli.main(["--config", str(config), "--resume"], progress=False)
        seen["err"] = capsys.readouterr().err
        raise checks.RunError("stopped by the test")

    monkeypatch.setattr(train, "make_train", while_compiling)
    assert cli.main(["--config", str(config)], progress=False) == loop.EXIT_USAGE
    monkeypatch.setattr(train, "make_train", make_train)
    assert seen["status"] == loop.EXIT_USAGE
    assert "is in use by process " in seen["err"] and "runs/tiny/" in seen["err"], seen["err"]


def test_gail_keeps_the_smallest_buffer_and_says_so(capsys):
    """An on-policy learner reads no replay: the trainer keeps the smallest transition buffer
    (two episodes per env) whatever replay_size says, and the header says it is not replay."""
    argv = ["--config", "pointmass_gail:smoke", "--workdir", "unused", "--dry-run",
            "--config.replay_size=100000"]
    assert cli.main(argv, progress=False) == loop.EXIT_OK
    memory = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("memory: "))
    config, _, _ = cli.parse_args(argv[:4])
    smallest = 2 * 30 * config.num_envs  # PointMass path episodes of 30 steps
    assert f"the smallest transition buffer ({smallest} per seed: learner gail trains on its " \
           f"rollouts, no replay; replay_size unused)" in memory, memory


def test_every_tools_usage_error_is_one_line_and_status_2(capsys):
    """The command-line tools beside vdx.run (their argparse) answer a usage error with one line,
    `<tool>: error: <what>`, naming the argument, and status 2: not the usage text, and not a
    traceback for a value argparse does not check itself (brax_ppo's JSON)."""
    cases = [(render.main, [], "vdx.render", "RUN_DIR"),
             (render.main, ["run", "--max-steps", "0"], "vdx.render", "--max-steps=0"),
             (plot.main, ["--metric"], "vdx.plot", "--metric"),
             (demos.main, ["record", "--episodes", "two"], "vdx.demos", "--episodes"),
             (brax_ppo.main, ["frob"], "vdx.brax_ppo", "frob"),
             (brax_ppo.main, ["train", "--env", "Hopper", "--out", "o", "--set", "batch_size=1.5"],
              "vdx.brax_ppo", "batch_size=<a JSON int>"),
             (brax_ppo.main, ["train", "--env", "Hopper", "--out", "o", "--set",
                              "normalize_observations=1"], "vdx.brax_ppo", "a JSON bool"),
             (brax_ppo.main, ["train", "--env", "Hopper", "--out", "o", "--env-kwargs", "{bad"],
              "vdx.brax_ppo", "--env-kwargs {bad: not JSON"),
             (brax_ppo.main, ["train", "--env", "Hopper", "--out", "o", "--env-kwargs", "[1]"],
              "vdx.brax_ppo", "accepted: a JSON object")]
    for main, argv, tool, fragment in cases:
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        out, err = capsys.readouterr()
        assert exit_.value.code == 2 and out == "", (argv, out)
        assert len(err.splitlines()) == 1 and err.startswith(f"{tool}: error: "), (argv, err)
        assert fragment in err, (argv, err)
