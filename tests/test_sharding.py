"""Seed sweeps sharded over devices and processes (vdx/sharding.py), on a tiny CliffWalk config.

The device tests run in a subprocess with `--xla_force_host_platform_device_count=6` (set before
JAX starts); the multi-process test runs two `python -m vdx.run --distributed` processes on
localhost (`jax.distributed`, CPU collectives over gloo). Every process uses the same XLA flags,
so their numbers compare bit for bit.

What is exact and what is not: a seed's numbers are bit-identical between runs whose devices
hold the same number of seed rows each (dummy padding rows included), and identical to the seed
trained alone when each device holds one. XLA:CPU rounds some small reductions differently for
a different number of seeds per device, so a 6-seed sweep on 4 devices (2 rows each) and on 1
device (6 rows) agree to float32 rounding (that grows slowly over training), with every count
(updates, episodes, divergence flags) equal.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys
import textwrap
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FAST_COMPILE, REPO, cli_env, tiny_config
from jax.interpreters import batching

from vdx import checkpoint as ckpt_lib
from vdx import cli, sharding, train
from vdx import logging as log_lib
from vdx.config import ConfigError

# Runs in a subprocess with 6 CPU devices: the CLI runs of a 6-seed sweep on 4, 3 and 1 devices,
# the resumes of the 4-device run's step-25 checkpoint on 1 and 2 devices, and at the trainer
# level each seed alone vs one seed per device, the collectives of the compiled 4-device chunk
# and the exactness of restoring on 1 and 2 devices.
DEVICE_SCRIPT = textwrap.dedent("""
    import copy, json, os, shutil, sys
    import jax, numpy as np
    from vdx import checkpoint as ckpt_lib, cli, sharding, train
    config_file, root = sys.argv[1], sys.argv[2]
    assert len(jax.devices()) == 6
    statuses = {}

    def run(name, devices):
        argv = ["--config", config_file, "--workdir", os.path.join(root, name),
                f"--config.devices={devices}"]
        statuses[name] = cli.main(argv, progress=False)

    run("four", 4)
    run("three", 3)
    run("one", 1)
    for devices in (1, 2):
        workdir = os.path.join(root, f"four_on_{devices}")
        shutil.copytree(os.path.join(root, "four"), workdir)
        shutil.rmtree(os.path.join(workdir, "checkpoints", "50"))
        run(f"four_on_{devices}", devices)

    config = cli.load_config_file(config_file)
    trainer = train.make_train(config)

    def layout(devices):
        c = copy.deepcopy(config)
        c.devices = str(devices)
        return sharding.select(c)

    out = {"statuses": statuses}

    # the 4-device checkpoint restored on 1 and 2 devices: the same real seeds, bit for bit
    checkpoints = ckpt_lib.Checkpointer(os.path.join(root, "four", "checkpoints"), read_only=True)
    restored = {}
    for n in (4, 2, 1):
        state, _ = checkpoints.restore(sharding.abstract_state(trainer, layout(n)), 25,
                                       sharding=layout(n).sharding)
        restored[n] = sharding.gather(sharding.freeze_padding(state, layout(n)), layout(n))
        out[f"restored_rows_{n}"] = int(state.iteration.shape[0])
    out["restore_exact"] = [ckpt_lib.tree_equal(restored[4], restored[n]) for n in (2, 1)]

    # each seed alone (a 1-seed program) vs the 6-seed sweep with one seed per device
    six = layout(6)
    state = sharding.init_seeds(trainer, six)
    chunk = trainer.sweep_chunk(25, sharding=six.sharding)
    for _ in range(2):
        state, _ = chunk(state)
    swept = sharding.gather(state, six)
    stacked, alone_chunk = train.init_seeds(trainer), trainer.sweep_chunk(25)
    same = []
    for i in range(config.num_seeds):
        alone = jax.tree.map(lambda x: x[i:i + 1], stacked)
        for _ in range(2):
            alone, _ = alone_chunk(alone)
        alone = sharding.gather(alone, sharding.Layout(six.mesh, 1, 1))
        same.append(ckpt_lib.tree_equal(alone, jax.tree.map(lambda x: x[i:i + 1], swept)))
    out["alone_exact"] = same

    # the compiled 4-device chunk: partitioned along the seeds, no collective
    four = layout(4)
    text = trainer.sweep_chunk(25, sharding=four.sharding).lower(
        sharding.abstract_state(trainer, four)).compile().as_text()
    out["collectives"] = [op for op in ("all-reduce", "all-gather", "all-to-all",
                                        "collective-permute", "reduce-scatter") if op in text]
    print("RESULT " + json.dumps(out))
    """)


def _records(workdir) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in log_lib.TIMING_FIELDS}
            for r in log_lib.read_metrics(workdir)]


def _assert_close(got: list[dict], want: list[dict]) -> None:
    """Equal records, floats to float32 rounding; counts and flags exactly."""
    assert [sorted(r) for r in got] == [sorted(r) for r in want]
    for g, w in zip(got, want):
        for k, v in w.items():
            if isinstance(v, float) or (isinstance(v, list) and any(isinstance(x, float)
                                                                    for x in v)):
                np.testing.assert_allclose(g[k], v, rtol=1e-4, atol=1e-6, err_msg=k)
            else:
                assert g[k] == v, k


def _final_state(workdir, config_file, step):
    """The real seeds of the run's checkpoint `step`, restored on this process's 1 device."""
    trainer = train.make_train(cli.load_config_file(config_file))
    checkpoints = ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints"), read_only=True)
    return checkpoints.restore(jax.eval_shape(lambda: train.init_seeds(trainer)), step)[0]


@pytest.fixture(scope="module")
def device_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("devices")
    config_file = root / "tiny6.py"
    config_file.write_text(tiny_config(seeds=6, steps=50))
    env = cli_env()
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count=6 {FAST_COMPILE}"
    proc = subprocess.run([sys.executable, "-c", DEVICE_SCRIPT, str(config_file), str(root)],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert result, proc.stdout[-4000:]
    return str(root), str(config_file), json.loads(result[0][len("RESULT "):]), proc.stdout


def test_device_sweep_reports_real_seeds_only(device_sweep):
    root, _, result, stdout = device_sweep
    assert set(result["statuses"].values()) == {0}
    assert "4 device(s) cpu:" in stdout and "2 frozen dummy seed(s)" in stdout
    assert "per device (2 seed(s) on each of 4 device(s), 2 of them frozen padding)" in stdout
    assert "diverged" not in stdout.replace("diverged/seeds", "")  # the dummies are never named
    for rec in log_lib.read_metrics(os.path.join(root, "four")):
        assert rec["seeds"] == 6 and rec["diverged/seeds"] == [0] * 6
        assert all(len(v) == 6 for k, v in rec.items() if k.endswith("/seeds"))
    assert result["collectives"] == []  # seeds never interact: no cross-device traffic


def test_device_sweep_matches_unpadded_one_device_and_alone(device_sweep):
    root, _, result, _ = device_sweep
    four = _records(os.path.join(root, "four"))
    # 4 devices x 2 rows (2 of them padding) = 3 devices x 2 rows (no padding), bit for bit
    assert _records(os.path.join(root, "three")) == four
    # every seed alone = one seed per device, bit for bit
    assert result["alone_exact"] == [True] * 6
    # 1 device x 6 rows: the same to float32 rounding, every count equal
    _assert_close(_records(os.path.join(root, "one")), four)


def test_device_checkpoint_restores_on_1_and_2_devices(device_sweep):
    root, config_file, result, _ = device_sweep
    assert result["restored_rows_4"] == 8 and result["restored_rows_2"] == 6
    assert result["restored_rows_1"] == 6
    assert result["restore_exact"] == [True, True]  # the real seeds, bit for bit
    four = _records(os.path.join(root, "four"))
    for devices in (1, 2):
        workdir = os.path.join(root, f"four_on_{devices}")
        resumed = _records(workdir)
        assert resumed[:2] == four[:2]  # the lines of the restored checkpoint, kept
        _assert_close(resumed, four)  # continued on 6 / 3 rows per device
        assert len(open(os.path.join(workdir, log_lib.RESUMES_FILE)).readlines()) == 1
    # a resume on 1 device continues exactly like the uninterrupted 1-device run (no update
    # happens before step 32, so both runs' step-25 states are equal bit for bit)
    assert _records(os.path.join(root, "four_on_1"))[2] == _records(os.path.join(root, "one"))[2]
    assert ckpt_lib.tree_equal(_final_state(os.path.join(root, "four_on_1"), config_file, 50),
                               _final_state(os.path.join(root, "one"), config_file, 50))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_shard_sweep_matches_single_process(tmp_path):
    config_file = tmp_path / "tiny4.py"
    config_file.write_text(tiny_config(seeds=4, steps=50))
    command = [sys.executable, "-m", "vdx.run", "--config", str(config_file)]
    port = _free_port()
    processes = []
    for index in range(2):  # one CPU device each
        env = cli_env()
        env.update(XLA_FLAGS=FAST_COMPILE, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                   JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(index))
        processes.append(subprocess.Popen(
            command + ["--workdir", str(tmp_path / "two"), "--distributed"], env=env,
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outputs = [p.communicate(timeout=600)[0] for p in processes]
    assert [p.returncode for p in processes] == [0, 0], outputs[0][-3000:] + outputs[1][-3000:]
    assert "2 device(s) cpu:" in outputs[0] and "on 2 processes" in outputs[0]
    assert "vdx.run: finished" not in outputs[1]  # process 0 alone reports
    # the reference: one process whose 2 devices hold 2 seeds each, as the 2 processes' do
    env = cli_env()
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count=2 {FAST_COMPILE}"
    single = subprocess.run(command + ["--workdir", str(tmp_path / "one")], env=env,
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert single.returncode == 0, single.stderr[-3000:]
    assert _records(tmp_path / "two") == _records(tmp_path / "one")  # per seed, bit for bit
    # each process wrote its own shards; the checkpoint restores on this process's 1 device
    step = str(tmp_path / "two" / "checkpoints" / "50")
    assert {n for n in os.listdir(os.path.join(step, "learner")) if n.startswith("ocdbt.process")
            } == {"ocdbt.process_0", "ocdbt.process_1"}
    assert ckpt_lib.tree_equal(_final_state(tmp_path / "two", str(config_file), 50),
                               _final_state(tmp_path / "one", str(config_file), 50))


def _round_trip(tmp_path, state, abstract, config, layout) -> bool:
    """Whether `state`, saved as a checkpoint and restored into `abstract`, equals itself."""
    checkpoints = ckpt_lib.Checkpointer(str(tmp_path / "checkpoints"))
    checkpoints.save(1, state, config=config, wall_seconds=1.0, metrics_lines=0)
    checkpoints.wait()
    restored, _ = checkpoints.restore_latest(abstract, config, sharding=layout.sharding)
    return ckpt_lib.tree_equal(jax.device_get(restored), jax.device_get(state))


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class _Contacts:
    """MuJoCo Warp's Data in small (`mujoco.mjx.warp.types.DataWarp`): a registered vmappable
    whose `shared` fields (its `DATA_NON_VMAP`: the contact buffer of every env a call steps)
    vmap passes through unstacked, while `per_env` is stacked as usual."""
    per_env: jax.Array
    shared: jax.Array
    shared_empty: jax.Array


batching.register_vmappable(
    _Contacts, int, int,
    lambda cont, _, c, axis: _Contacts(cont(c.per_env, axis), c.shared, c.shared_empty),
    lambda cont, size, c, axis: _Contacts(cont(size, c.per_env, axis), c.shared, c.shared_empty),
    None)


def test_state_arrays_all_envs_share_keep_their_shape_through_a_checkpoint(tmp_path):
    """physics="warp": a train state's MuJoCo Warp contact arrays (393,216 x ... for
    warp_max_envs 8192; some of size 0) have no seed axis. The restore target gave every leaf
    one, so a warp run's checkpoint did not fit its own code (H200, 2026-12-25 11:08: "only this
    code has env_state/data/physics/_impl/cdof_tri_col, ..."). Now `abstract_state` keeps
    their shapes, the state round-trips, and more than one device is refused in one line."""
    config_file = tmp_path / "tiny.py"
    config_file.write_text(tiny_config(seeds=3, steps=50))
    base = train.make_train(cli.load_config_file(str(config_file)))

    def init(key, hparams):  # the tiny trainer's state with a Warp-like env part beside it
        contacts = _Contacts(jnp.ones(4), jnp.arange(15.0).reshape(5, 3),
                             jnp.zeros((0, 2), jnp.int32))
        state = base.init(key, hparams)
        return state.replace(env_state=(state.env_state, contacts))
    trainer = types.SimpleNamespace(config=base.config, init=init)
    layout = sharding.select(base.config)
    stacked = train.seed_stacked(trainer)
    assert stacked.env_state[1] == _Contacts(True, False, False)
    assert all(jax.tree.leaves(stacked.replace(env_state=stacked.env_state[0])))
    abstract = sharding.abstract_state(trainer, layout)
    contacts = abstract.env_state[1]
    assert contacts.per_env.shape == (3, 4) and contacts.shared.shape == (5, 3)
    assert contacts.shared_empty.shape == (0, 2)

    state = train.init_seeds(trainer)
    assert _round_trip(tmp_path, state, abstract, base.config, layout)

    two_devices = types.SimpleNamespace(num_devices=2, padded=4, sharding=layout.sharding)
    with pytest.raises(ConfigError, match=r"devices=.*shared? .*accepted: devices=1"):
        sharding.abstract_state(types.SimpleNamespace(config=base.config, init=init), two_devices)


def test_warp_train_state_restores_from_its_checkpoint(tmp_path):
    """The same on MuJoCo Warp itself (warp-lang only): the tiny config's TD3 on Hopper with
    physics="warp" (its state holds 22 contact arrays without the seed axis) restores from its
    checkpoint into `abstract_state`, equal leaf for leaf."""
    pytest.importorskip("warp")
    config_file = tmp_path / "tiny_warp.py"
    config_file.write_text(tiny_config(seeds=2, steps=50).replace(
        'c.env_name = "CliffWalk"',
        'c.env_name = "Hopper"\n    c.env_kwargs.physics = "warp"\n    c.env_kwargs.warp_max_envs = 4\n'
        '    c.env_kwargs.episode_length = 50'))
    config = cli.load_config_file(str(config_file))
    trainer = train.make_train(config)
    layout = sharding.select(config)
    state = sharding.init_seeds(trainer, layout)
    stacked = jax.tree.leaves(train.seed_stacked(trainer))
    assert not all(stacked) and any(stacked)
    assert _round_trip(tmp_path, state, sharding.abstract_state(trainer, layout), config, layout)
