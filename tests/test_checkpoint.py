"""vdx.checkpoint on a small TrainState-shaped pytree (no training, no compilation of note).

Round trip (typed PRNG keys, None and zero-size leaves, the replay item), keep-last-K, interrupted saves (a
leftover tmp dir, a partially written step dir, a real SIGKILL during a save), config checks.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import cli_env
from flax import struct

from vdx import checkpoint as ckpt_lib
from vdx import config as config_lib


@struct.dataclass
class Buffer:
    data: dict
    head: jax.Array
    max_episode_length: int = struct.field(pytree_node=False, default=5)


@struct.dataclass
class State:
    params: dict
    flow: Any  # None, as for td3 / her
    buffer: Buffer
    key: jax.Array  # (S,) typed keys
    env_key: jax.Array  # (S, B) typed keys
    iteration: jax.Array


def make_state(seed: int = 0, seeds: int = 2, rows: int = 16) -> State:
    k = jax.random.key(seed)
    a, b = jax.random.split(k)
    return State(params={"dense": {"kernel": jax.random.normal(a, (seeds, 3, 4)),
                                   "bias": jnp.arange(seeds * 4, dtype=jnp.float32).reshape(seeds, 4)},
                         "opt": (jnp.zeros((seeds,), jnp.int32), {"nu": jnp.ones((seeds, 4))}),
                         "empty": jnp.zeros((seeds, 0, 3), jnp.float32)},  # as in mjx.Data
                 flow=None,
                 buffer=Buffer(data={"obs": jax.random.uniform(b, (seeds, rows, 2, 3))},
                               head=jnp.full((seeds,), 7, jnp.int32)),
                 key=jax.random.split(jax.random.key(seed + 1), seeds),
                 env_key=jax.random.split(jax.random.key(seed + 2), seeds * 2).reshape(seeds, 2),
                 iteration=jnp.full((seeds,), 10 * (seed + 1), jnp.int32))


def save(checkpointer, step, state, config=None, **kw):
    """A save, waited for (its files are written when this returns)."""
    checkpointer.save(step, state, config=config or config_lib.base_config(),
                      wall_seconds=kw.get("wall", 1.5), metrics_lines=kw.get("lines", 3))
    checkpointer.wait()


def test_round_trip_is_exact(tmp_path):
    state = make_state()
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt")
    save(c, 10, state)
    restored, meta = c.restore(jax.eval_shape(lambda: state), 10)
    assert ckpt_lib.tree_equal(restored, state)
    assert jax.dtypes.issubdtype(restored.key.dtype, jax.dtypes.prng_key)
    assert restored.flow is None and restored.buffer.max_episode_length == 5
    assert restored.params["empty"].shape == (2, 0, 3)
    assert meta["step"] == 10 and meta["metrics_lines"] == 3 and meta["wall_seconds"] == 1.5
    assert meta["config"]["gamma"] == 0.98
    # restored keys drive jax.random exactly like the originals
    assert np.array_equal(jax.random.key_data(jax.random.split(restored.key[1])),
                          jax.random.key_data(jax.random.split(state.key[1])))
    # the learner alone (vdx.render): the buffer stays abstract
    learner_only, _ = c.restore(jax.eval_shape(lambda: state), 10, replay=False)
    assert isinstance(learner_only.buffer.data["obs"], jax.ShapeDtypeStruct)
    assert np.array_equal(learner_only.params["dense"]["kernel"], state.params["dense"]["kernel"])
    assert {"learner", "meta", "replay"} <= set(os.listdir(tmp_path / "ckpt" / "10"))
    c.close()


def test_keeps_last_k(tmp_path):
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt", keep=2)
    for step in (1, 2, 3, 4, 5):
        save(c, step, make_state(step))
    assert c.steps() == [4, 5]
    restored, meta = c.restore_latest(jax.eval_shape(make_state))
    assert meta["step"] == 5 and ckpt_lib.tree_equal(restored, make_state(5))


def test_interrupted_saves_fall_back_to_last_complete(tmp_path):
    directory = tmp_path / "ckpt"
    c = ckpt_lib.Checkpointer(directory, keep=3)
    save(c, 1, make_state(1))
    save(c, 2, make_state(2))
    c.close()
    # a save killed before its rename: orbax's tmp dir
    tmp = directory / "3.orbax-checkpoint-tmp-1700000000"
    (tmp / "learner").mkdir(parents=True)
    (tmp / "learner" / "_METADATA").write_text("{")
    # a step dir whose contents are partial (e.g. copied half-way or damaged)
    (directory / "4" / "learner").mkdir(parents=True)
    (directory / "4" / "learner" / "_METADATA").write_text("{")
    warnings = []
    c = ckpt_lib.Checkpointer(directory, keep=3)
    restored, meta = c.restore_latest(jax.eval_shape(make_state), log=warnings.append)
    assert meta["step"] == 2 and ckpt_lib.tree_equal(restored, make_state(2))
    assert len(warnings) == 1 and "checkpoint step 4 is unreadable" in warnings[0]
    assert os.listdir(str(directory) + ".incomplete")
    save(c, 4, make_state(4))  # the run goes on and can write step 4 again
    assert c.steps() == [1, 2, 4]
    assert not tmp.exists()  # tmp dirs of killed saves are cleaned once a run reopens
    assert c.restore_latest(jax.eval_shape(make_state))[1]["step"] == 4


def test_an_intact_checkpoint_of_another_train_state_stops_and_moves_nothing(tmp_path):
    """A checkpoint written by other code (here: the learner's state gained a field, as HER's
    relabel probability did) is no damage: restore_latest raises CheckpointMismatch naming the
    leaves that differ, in one line, and the run's checkpoints stay where they are."""
    directory = tmp_path / "ckpt"
    c = ckpt_lib.Checkpointer(directory, keep=3)
    save(c, 1, make_state(1))
    save(c, 2, make_state(2))
    c.close()

    def grown(seed=0):
        state = make_state(seed)
        return state.replace(params={**state.params, "relabel_probability": jnp.zeros((2,))})

    c = ckpt_lib.Checkpointer(directory, keep=3)
    with pytest.raises(ckpt_lib.CheckpointMismatch) as err:
        c.restore_latest(jax.eval_shape(grown), log=pytest.fail)
    message = str(err.value)
    assert "\n" not in message and f"checkpoint {directory / '2'} is intact" in message
    assert "only this code has params/relabel_probability" in message, message
    assert c.steps() == [1, 2] and not os.path.exists(str(directory) + ".incomplete")
    assert c.restore_latest(jax.eval_shape(make_state))[1]["step"] == 2  # the code that wrote it


def test_read_only_never_moves_anything(tmp_path):
    directory = tmp_path / "ckpt"
    c = ckpt_lib.Checkpointer(directory)
    save(c, 1, make_state(1))
    (directory / "2" / "learner").mkdir(parents=True)
    reader = ckpt_lib.Checkpointer(directory, read_only=True)
    _, meta = reader.restore_latest(jax.eval_shape(make_state), log=lambda *_: None)
    assert meta["step"] == 1 and (directory / "2").exists()


KILLED_SAVER = textwrap.dedent("""
    import sys, jax, jax.numpy as jnp
    sys.path.insert(0, {tests!r})
    from test_checkpoint import make_state, save
    from vdx import checkpoint as ckpt_lib
    c = ckpt_lib.Checkpointer({directory!r}, keep=5)
    save(c, 1, make_state(1, rows={rows}))
    print("saved 1", flush=True)
    big = make_state(2, rows={rows})  # ~100 MB of buffer: a save takes a while
    print("saving 2", flush=True)
    save(c, 2, big)
    print("saved 2", flush=True)
    """)


def test_sigkill_during_save_leaves_previous_checkpoint(tmp_path):
    directory = str(tmp_path / "ckpt")
    rows = 2_000_000
    script = KILLED_SAVER.format(tests=os.path.dirname(__file__), directory=directory, rows=rows)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env=cli_env())
    try:
        for line in proc.stdout:
            if line.startswith("saving 2"):
                break
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    left = sorted(os.listdir(directory))
    print("after the kill:", left)
    c = ckpt_lib.Checkpointer(directory, keep=5)
    warnings = []
    restored = c.restore_latest(jax.eval_shape(lambda: make_state(rows=rows)),
                                log=warnings.append)
    assert not warnings  # a killed save never leaves a step dir that looks complete
    step = restored[1]["step"]
    if step == 1:  # killed midway, as intended
        assert ckpt_lib.tree_equal(restored[0], make_state(1, rows=rows))
    else:  # the save beat the kill: then it must be complete
        assert step == 2
    assert not [n for n in os.listdir(directory) if "tmp" in n]


def test_config_mismatch_is_refused(tmp_path):
    config = config_lib.base_config()
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt")
    save(c, 1, make_state(1), config)
    other = config_lib.base_config()
    other.critic_lr = 1e-3
    other.uvd.flow_layers = 2
    with pytest.raises(ckpt_lib.CheckpointMismatch) as e:
        c.restore_latest(jax.eval_shape(make_state), other)
    message = str(e.value)
    assert "critic_lr: 0.0008 (checkpoint) vs 0.001 (now)" in message
    assert "uvd.flow_layers: 6 (checkpoint) vs 2 (now)" in message
    assert "only num_train_steps, eval_every" in message
    # fields that may change on resume
    resumable = config_lib.base_config()
    resumable.num_train_steps *= 2
    resumable.eval_every = 7
    resumable.eval_episodes = 3
    resumable.checkpoint_every = 100
    resumable.checkpoint_minutes = 0.0
    resumable.keep_checkpoints = 9
    resumable.name = "renamed"
    assert c.restore_latest(jax.eval_shape(make_state), resumable)[1]["step"] == 1
    assert ckpt_lib.config_differences(config, resumable) == []
    # a tuple and its json list are the same value
    listed = config_lib.base_config()
    listed.actor_hidden = [400, 400]
    assert ckpt_lib.config_differences(config, listed) == []


# ------------------------------------------------------------------------------ checksums
def _flip_byte(path) -> None:
    """One byte inverted in the middle of `path`: same size, different bytes."""
    with open(path, "r+b") as f:
        f.seek(os.path.getsize(path) // 2)
        b = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([b[0] ^ 0xFF]))


def _largest_file(directory) -> str:
    files = [os.path.join(root, n) for root, _, names in os.walk(directory) for n in names]
    return max(files, key=os.path.getsize)


def test_checksums_written_with_every_step(tmp_path):
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt", keep=3)
    for step in (1, 2, 3):
        save(c, step, make_state(step))
    for step in (1, 2, 3):  # later saves and deletions leave the earlier steps' files as written
        step_dir = str(tmp_path / "ckpt" / str(step))
        sums = json.load(open(os.path.join(step_dir, ckpt_lib.CHECKSUMS_FILE)))
        assert sums["algorithm"] == "sha256"
        assert any(p.startswith("learner/") for p in sums["files"])
        assert any(p.startswith("replay/") for p in sums["files"])
        assert ckpt_lib.verify_checksums(step_dir) is True
    assert c.restore_meta(3)["format"] == ckpt_lib.FORMAT == 2


@pytest.mark.parametrize("item", ["learner", "replay", "meta"])
def test_flipped_bytes_fall_back_to_previous(tmp_path, item):
    """A checkpoint file with bytes flipped at the same size is caught on restore (not loaded):
    the step is moved aside with a warning naming the file, and the previous step restored."""
    directory = tmp_path / "ckpt"
    c = ckpt_lib.Checkpointer(directory, keep=3)
    save(c, 1, make_state(1))
    save(c, 2, make_state(2))
    damaged = _largest_file(directory / "2" / item)
    size = os.path.getsize(damaged)
    _flip_byte(damaged)
    assert os.path.getsize(damaged) == size
    rel = os.path.relpath(damaged, directory / "2")
    if item == "replay":  # vdx.render reads the learner only: a damaged buffer does not stop it
        reader = ckpt_lib.Checkpointer(directory, read_only=True)
        _, meta = reader.restore_latest(jax.eval_shape(make_state), replay=False,
                                        log=pytest.fail)
        assert meta["step"] == 2
    warnings = []
    restored, meta = c.restore_latest(jax.eval_shape(make_state), log=warnings.append)
    assert meta["step"] == 1 and ckpt_lib.tree_equal(restored, make_state(1))
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith(f"warning: checkpoint step 2 is damaged (the bytes of {rel} "
                                  f"differ from the sha256 written with it); moved it to "), warnings
    assert warnings[0].endswith("and trying the previous one")
    assert c.steps() == [1] and os.listdir(str(directory) + ".incomplete")


def test_missing_checksums_fall_back_and_format_1_loads_unverified(tmp_path, monkeypatch):
    directory = tmp_path / "ckpt"
    c = ckpt_lib.Checkpointer(directory, keep=5)
    save(c, 1, make_state(1))
    save(c, 2, make_state(2))
    # a save killed after orbax's rename, before checksums.json: not trusted
    os.remove(directory / "2" / ckpt_lib.CHECKSUMS_FILE)
    warnings = []
    _, meta = c.restore_latest(jax.eval_shape(make_state), log=warnings.append)
    assert meta["step"] == 1
    assert len(warnings) == 1 and "checkpoint step 2 is damaged (it has no checksums.json (its " \
        "save was interrupted" in warnings[0]
    # a checkpoint written before checksums existed (format 1) is restored as it is
    monkeypatch.setattr(ckpt_lib, "FORMAT", 1)
    save(c, 3, make_state(3))
    os.remove(directory / "3" / ckpt_lib.CHECKSUMS_FILE)
    restored, meta = c.restore_latest(jax.eval_shape(make_state), log=pytest.fail)
    assert meta["step"] == 3 and meta["format"] == 1
    assert ckpt_lib.tree_equal(restored, make_state(3))


# ------------------------------------------------------------------------------ async saves
def test_async_save_is_a_snapshot_of_a_donated_state(tmp_path, monkeypatch):
    """`save` returns before anything is written (the write is held back here until the state
    has been donated to, and overwritten by, a jitted step); what is restored is the state as it
    was at `save`, bit for bit."""
    import threading
    gate = threading.Event()
    original = ckpt_lib.Checkpointer._write

    def held(self, *args):
        assert gate.wait(timeout=60)
        original(self, *args)
    monkeypatch.setattr(ckpt_lib.Checkpointer, "_write", held)
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt")
    state = make_state(3)
    c.save(5, state, config=config_lib.base_config(), wall_seconds=2.0, metrics_lines=4)
    assert c.saved_step is None and not os.path.exists(tmp_path / "ckpt" / "5")  # in flight
    step = jax.jit(lambda t: jax.tree.map(lambda x: x * 0 + 7, t), donate_argnums=0)
    arrays = (state.params["dense"], state.buffer.data)
    overwritten = step(arrays)
    assert arrays[1]["obs"].is_deleted()  # donated: the save kept no view of its buffer
    assert float(overwritten[1]["obs"].min()) == 7.0
    gate.set()
    c.wait()
    assert c.saved_step == 5
    restored, meta = c.restore(jax.eval_shape(make_state), 5)
    assert ckpt_lib.tree_equal(restored, make_state(3))
    assert meta["step"] == 5 and meta["metrics_lines"] == 4
    assert ckpt_lib.verify_checksums(str(tmp_path / "ckpt" / "5")) is True
    c.close()


def test_background_save_failure_surfaces_with_its_step(tmp_path, monkeypatch):
    """A save that fails in the background (ENOSPC from orbax's write) is raised once, as
    SaveFailed naming its step, at the next sync point; the checkpoint before it still restores,
    and the logger muted for the background write is restored by close."""
    import errno
    import logging
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt", keep=3)
    save(c, 1, make_state(1))
    original = type(c._manager).save

    def full_disk(manager, step, *a, **k):
        if step == 2:
            raise OSError(errno.ENOSPC, "No space left on device", "/ckpt/2/replay/d/x")
        return original(manager, step, *a, **k)
    monkeypatch.setattr(type(c._manager), "save", full_disk)
    level = logging.getLogger("absl").level
    c.save(2, make_state(2), config=config_lib.base_config(), wall_seconds=1.0, metrics_lines=3)
    c._thread.join()
    with pytest.raises(ckpt_lib.SaveFailed) as e:
        c.check()  # never waits; raises once the write has failed
    assert e.value.step == 2
    assert str(e.value).startswith("the checkpoint of step 2 could not be written (")
    assert isinstance(e.value.__cause__, OSError) and e.value.__cause__.errno == errno.ENOSPC
    from vdx import loop
    assert loop.io_error(e.value).errno == errno.ENOSPC
    c.check()  # raised once
    assert c.saved_step == 1 and c.steps() == [1]
    restored, meta = c.restore_latest(jax.eval_shape(make_state), log=pytest.fail)
    assert meta["step"] == 1 and ckpt_lib.tree_equal(restored, make_state(1))
    c.close()
    assert logging.getLogger("absl").level == level


def test_close_completes_the_save_in_flight(tmp_path):
    """close (as the runner does on an interrupt) waits for the save in flight: it is complete,
    checksums included, when close returns."""
    c = ckpt_lib.Checkpointer(tmp_path / "ckpt")
    c.save(1, make_state(1, rows=200_000), config=config_lib.base_config(), wall_seconds=1.0,
           metrics_lines=1)
    c.close()
    assert ckpt_lib.verify_checksums(str(tmp_path / "ckpt" / "1")) is True
    reader = ckpt_lib.Checkpointer(tmp_path / "ckpt", read_only=True)
    restored, _ = reader.restore_latest(jax.eval_shape(lambda: make_state(rows=200_000)),
                                        log=pytest.fail)
    assert ckpt_lib.tree_equal(restored, make_state(1, rows=200_000))
