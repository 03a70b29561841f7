"""The pure parts of the benchmark scripts: throughput.py's variants and warm-up, chunk_phase.py's
legs, profile_step.py's
attribution of device kernels to named scopes, plot_fetch_seeds.py's rows and collapse marks,
plot_one_demo.py's rows, imitation_gait.py's speed, stride and closeness, program_size.py's
rows."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO

sys.path.insert(0, os.path.join(REPO, "benchmarks"))
import chunk_phase  # noqa: E402
import imitation_gait  # noqa: E402
import plot_fetch_seeds  # noqa: E402
import plot_one_demo  # noqa: E402
import profile_step  # noqa: E402
import program_size  # noqa: E402
import throughput  # noqa: E402
from vdx import train  # noqa: E402


def test_variants_parse_into_names_and_overrides():
    assert throughput.parse_variant("base") == ("base", [])
    assert throughput.parse_variant("bf16:actor_precision=bf16,critic_precision=bf16") == (
        "bf16", ["actor_precision=bf16", "critic_precision=bf16"])


def test_kernels_count_towards_the_innermost_named_scope():
    hlo = "\n".join([
        '  %fusion.1 = f32[4] fusion(%p), kind=kLoop, metadata={op_name="jit(f)/while/body/'
        'critic_step/transpose(jvp(TwinCritic))/dot_general" source_file="x.py"}',
        '  ROOT %fusion.2 = f32[4] fusion(%q), metadata={op_name="jit(f)/env_step/vmap()/add"}',
        '  %copy.3 = f32[4] copy(%r)',
    ])
    names = profile_step.op_names(hlo)
    assert profile_step.scope_of(names["fusion.1"]) == "critic_step"
    assert profile_step.scope_of(names["fusion.2"]) == "env_step"
    events = [{"ph": "X", "ts": 0, "dur": 10, "args": {"hlo_op": "fusion.1"}},
              {"ph": "X", "ts": 5, "dur": 10, "args": {"hlo_op": "fusion.2"}},
              {"ph": "X", "ts": 30, "dur": 4, "args": {"hlo_op": "copy.3"}},
              {"ph": "X", "ts": 0, "dur": 40, "args": {"hlo_op": "while.4"}}]  # a container
    summary = profile_step.summarize(events, names, updates=2)
    assert summary["kernels"] == 3 and summary["kernels_per_update"] == 1.5
    assert summary["scopes"]["critic_step"]["seconds"] == pytest.approx(10e-6)
    assert summary["scopes"]["copy (xla)"]["kernels"] == 1
    # busy time is the union of the intervals: [0, 15] and [30, 34]
    assert profile_step.busy_seconds(events[:3]) == pytest.approx(19e-6)


@pytest.mark.parametrize("learner,scopes", [
    ("vdi", {"density_refresh", "flow_step", "sample_density", "td_target", "critic_step",
             "actor_step", "action_diagnostics", "target_update"}),
    pytest.param("bc", {"actor_step", "sample_visited"}, marks=pytest.mark.heavy),
    pytest.param("gail", {"ppo_step", "discriminator_step"}, marks=pytest.mark.heavy)])
def test_imitation_learners_name_the_scopes_a_profile_attributes(learner, scopes):
    """Each part of an imitation learner's update is a named scope of profile_step.SCOPES: its
    compiled chunk holds instructions of each (the GPU profile of issue 24 splits by them)."""
    import jax

    from vdx import cli, train
    c = cli.load_config_file(os.path.join(REPO, "experiments", f"pointmass_{learner}.py:smoke"))
    trainer = train.make_train(c)
    state = jax.eval_shape(lambda: train.init_seeds(trainer))
    hlo = trainer.sweep_chunk(2).lower(state).compile().as_text()
    found = {profile_step.scope_of(name) for name in profile_step.op_names(hlo).values()}
    assert scopes <= found, scopes - found


def test_fetch_seed_rows_take_the_record_at_the_mark_and_flag_collapsed_and_over_estimating_critics(tmp_path):
    recs = [{"step": 0, "env_steps": 0, "eval_success_final/seeds": [0.0, 0.0, 0.0]}]
    for step, success, q_max, q_mean, sat in (
            (1, [0.2, 0.0, 0.0], [-3.0, -49.5, 30.0], [-5.0, -49.9, 20.0], [0.0, 0.9, 0.0]),
            (2, [0.95, 0.0, 0.0], [-2.0, -49.9, 45.0], [-4.0, -50.0, 17.0], [0.0, 1.0, 0.1]),
            (3, [1.0, 0.0, 0.0], [-1.0, -50.0, 47.0], [-3.0, -50.0, 16.0], [0.0, 1.0, 0.1])):
        recs.append({"step": step, "env_steps": step * 500_000,
                     "eval_success_final/seeds": success, "q_max/seeds": q_max,
                     "q_mean/seeds": q_mean, "critic_saturation/seeds": sat})
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    out = tmp_path / "rows.json"
    plot_fetch_seeds.main(["--run", f"her:preset={path}", "--out", str(tmp_path / "p.png"),
                           "--json", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert [(r["learner"], r["variant"], r["seed"], r["env_steps"], r["success_final"])
            for r in rows] == [("her", "preset", 0, 1_000_000, 0.95),
                               ("her", "preset", 1, 1_000_000, 0.0),
                               ("her", "preset", 2, 1_000_000, 0.0)]
    c = plot_fetch_seeds.seed_curves(str(path))
    assert [plot_fetch_seeds.critic_state(c, seed) for seed in range(3)] == [
        "", "collapsed", "over-estimating"]
    assert (tmp_path / "p.png").stat().st_size > 0
    # 45 of 50 episodes, as float32 logs it, is 0.9; one noisy evaluation is read with its window
    assert plot_fetch_seeds.reaches(0.8999999761581421) and not plot_fetch_seeds.reaches(0.88)
    assert plot_fetch_seeds.trailing_mean([0.0, 0.96, 0.94, 0.98, 0.78]) == pytest.approx(0.915)
    # a second seed set of the same run (another session, config.seed 1) adds its seeds after
    # these, at the evaluations both logged (this one stopped at 1M env steps)
    more = tmp_path / "more.jsonl"
    more.write_text("".join(json.dumps({**r, "eval_success_final/seeds": [0.5],
                                        **({"q_max/seeds": [-1.0], "q_mean/seeds": [-2.0],
                                            "critic_saturation/seeds": [0.0]}
                                           if r["step"] else {})}) + "\n"
                            for r in recs[:3]))
    c = plot_fetch_seeds.merged_curves([str(path), str(more)])
    assert c["env_steps"] == [0, 500_000, 1_000_000] and len(c["success"]) == 4
    assert [s[-1] for s in c["success"]] == [0.95, 0.0, 0.0, 0.5]
    assert [plot_fetch_seeds.critic_state(c, seed) for seed in range(4)] == [
        "", "collapsed", "over-estimating", ""]
    plot_fetch_seeds.main(["--run", f"her:preset={path}+{more}", "--out",
                           str(tmp_path / "p2.png"), "--json", str(out)])
    assert [r["seed"] for r in json.loads(out.read_text())["rows"]] == [0, 1, 2, 3]


def test_a_uvd_critic_over_estimates_where_its_density_bound_is_active_on_no_target(tmp_path):
    """UVD's Q is a scaled density (positive, its fixed point at most the density's largest
    value), so Q above 0 says nothing: its critic over-estimates where the bootstrap is above
    almost every density of the batch, as on the H200's two UVD seeds of 2026-12-25 (Q 9 and 58,
    the bound active on 0.009% and 0.028% of the targets)."""
    recs = [{"step": 0, "env_steps": 0, "eval_success_final/seeds": [0.0, 0.0]},
            {"step": 1000, "env_steps": 64_000, "eval_success_final/seeds": [0.0, 0.0],
             "q_max/seeds": [92.3, 1.18], "q_mean/seeds": [58.5, 0.274],
             "bound_active_fraction/seeds": [2.8e-4, 0.038]}]
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    c = plot_fetch_seeds.seed_curves(str(path))
    assert [plot_fetch_seeds.critic_state(c, seed) for seed in range(2)] == [
        "over-estimating", ""]


def test_one_demo_rows_are_each_seeds_last_evaluation_with_falls_where_logged(tmp_path, capsys):
    def run(name, recs):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
        return str(tmp_path / name)
    vdi = run("vdi", [{"step": s, "env_steps": s * 1000, "wall_seconds": 60.0 * s,
                       "eval_normalized_return/seeds": [0.1 * s, 0.2 * s],
                       "eval_fall_fraction/seeds": [1.0 / (s + 1), 0.0]} for s in range(4)])
    bc = run("bc", [{"step": 0, "env_steps": 0, "train_reward": -1.0},  # no evaluation: skipped
                    {"step": 2, "env_steps": 2000, "wall_seconds": 5.0,
                     "eval_normalized_return/seeds": [0.05]}])
    out = tmp_path / "rows.json"
    assert plot_one_demo.main(["--run", f"humanoid:vdi={vdi}", "--run", f"humanoid:bc={bc}",
                               "--out", str(tmp_path / "p.png"), "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert rows == [
        {"env": "humanoid", "learner": "vdi", "seed": 0, "env_steps": 3000,
         "return_fraction": 0.3, "fall_fraction": 0.25},
        {"env": "humanoid", "learner": "vdi", "seed": 1, "env_steps": 3000,
         "return_fraction": 0.6, "fall_fraction": 0.0},
        {"env": "humanoid", "learner": "bc", "seed": 0, "env_steps": 2000,
         "return_fraction": 0.05}]
    assert "| bc | 0 | 2,000 | 0.050 | - |" in capsys.readouterr().out
    assert (tmp_path / "p.png").stat().st_size > 0
    with pytest.raises(SystemExit, match="accepted: ENV:LEARNER=RUN_DIR"):
        plot_one_demo.main(["--run", vdi])
    # one setting of a grid: seed 1 only, its row keeping its number
    assert plot_one_demo.main(["--run", f"humanoid:vdi={vdi}@1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rows"] == [
        {"env": "humanoid", "learner": "vdi", "seed": 1, "env_steps": 3000,
         "return_fraction": 0.6, "fall_fraction": 0.0}]
    with pytest.raises(SystemExit, match="the run has seeds 0-1"):
        plot_one_demo.main(["--run", f"humanoid:vdi={vdi}@2"])


def _gait_file(path, hz, speeds, phase_shift=0.0):
    """A HalfCheetah-shaped file: joint angles sin(2 pi hz t + phase), qvel[0] the speed."""
    from vdx import demofile
    t = np.arange(1000) * 0.05
    b = len(speeds)
    obs = np.zeros((b, 1000, 16), np.float32)
    obs[:, :, 2:8] = np.sin(2 * np.pi * hz * t + phase_shift)[None, :, None]
    obs[:, :, 8:] = np.cos(2 * np.pi * hz * t)[None, :, None]
    qvel = np.zeros((b, 1001, 9), np.float32)
    qvel[:, :, 0] = np.asarray(speeds, np.float32)[:, None]
    demos = demofile.Demonstrations(
        obs=obs, actions=np.zeros((b, 1000, 6), np.float32), rewards=np.zeros((b, 1000), np.float32),
        lengths=np.full((b,), 1000, np.int32), qpos=np.zeros((b, 1001, 9), np.float32), qvel=qvel,
        returns=np.zeros((b,), np.float32), env_name="HalfCheetah-NonExploitable", env_kwargs={},
        source="test", created="2026-12-21T00:00:00+00:00")
    return demofile.save(demos, str(path))


def test_gait_rows_give_speed_stride_and_closeness_to_the_shown_states(tmp_path, capsys):
    demos = _gait_file(tmp_path / "demos.npz", hz=4.0, speeds=[8.0] * 5)
    slow = _gait_file(tmp_path / "slow.npz", hz=4.0, speeds=[4.0])  # the same states, half speed
    rows = imitation_gait.compare(demos, [slow], skip=200)
    assert [r["x_velocity_fraction"] for r in rows] == [1.0] * 4 + [0.5]
    assert all(r["stride_hz"] == 4.0 for r in rows)
    assert rows[-1]["stride_length"] == 1.0 and rows[0]["stride_length"] == 2.0
    assert rows[-1]["nn_shown"] == rows[0]["nn_shown"]  # as close as an expert trajectory
    assert rows[-1]["nn_all"] < 0.05
    out = tmp_path / "gait.json"
    assert imitation_gait.main(["--demos", demos, slow, "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rows"][-1]["x_velocity"] == 4.0
    assert imitation_gait.main(["--demos", demos, str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("imitation_gait: error: ") and "missing.npz" in err[0]


def test_program_size_rows_name_each_program_its_size_and_compile_time(capsys):
    rows = program_size.env_programs("PointMass", batch=2, compile_too=True)
    assert [r["program"] for r in rows] == ["PointMass step x2", "PointMass reset x2",
                                             "PointMass step_with_auto_reset x2"]
    step, reset, auto = (r["hlo_chars"] for r in rows)
    assert min(step, reset) > 0 and auto > max(step, reset)  # the auto-reset holds both
    assert all(isinstance(r["compile_s"], float) and isinstance(r["lower_s"], float)
               for r in rows)
    assert program_size.env_programs("PointMass", 2, compile_too=False)[0]["compile_s"] is None
    assert "PointMass step_with_auto_reset x2" in capsys.readouterr().out


@pytest.mark.parametrize("jobs,message", [(["vdi_rate:10", "nope:5"], "unknown job nope"),
                                          (["collapse:5m"], "collapse:5m: SECONDS")])
def test_gpu_session_refuses_bad_jobs_before_starting_any(tmp_path, jobs, message):
    result = subprocess.run(["bash", os.path.join(REPO, "benchmarks", "gpu_session.sh"),
                             str(tmp_path / "out"), *jobs], cwd=REPO, capture_output=True,
                            text=True, env={**os.environ, "ROOT": str(tmp_path)})
    assert result.returncode == 2 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "stage").exists() and not (tmp_path / "out").exists()


def test_warm_up_passes_every_burn_in_so_timed_chunks_make_all_their_updates():
    """throughput.py and profile_step.py time chunks after `warm_up`: VDI's critic and actor
    start only after their burn-ins, and the timed chunks are past them, as most of a run is
    (before, the warm-up stopped once the buffer passed min_replay_size)."""
    c, trainer = throughput.build("experiments/pointmass_vdi.py:smoke",
                                  ["vdi.density_burnin=20", "actor_burnin=30",
                                   "updates_per_train_step=2"], seeds=2, envs=4)
    compiled = trainer.sweep_chunk(5)
    state = throughput.warm_up(compiled, train.init_seeds(trainer))
    assert int(np.min(np.asarray(state.updates))) >= 30
    _, metrics = compiled(state)
    for flag in ("critic_updated", "actor_updated"):
        assert np.all(np.asarray(metrics[flag]) == 1.0), flag


def test_benchmark_configs_are_validated_in_one_line_before_the_trainer_is_made(capsys,
                                                                               monkeypatch):
    """throughput.build (throughput.py, profile_step.py, chunk_phase.py) validates the config as
    the runner does: GAIL's 2,048-step PPO minibatch against 8 envs x 64 steps, and GAIL given
    one update per env step, are one line naming the field and exit status 2, not a reshape
    traceback inside the trace; the sizes the GPU jobs pass build."""
    monkeypatch.setattr(train, "make_train", lambda c: pytest.fail("made the trainer"))
    for overrides, envs, field in (([], 8, "config.batch_size=2048"),
                                   ([], 32, "config.updates_per_train_step=2048")):
        with pytest.raises(SystemExit) as exit_info:
            throughput.build("experiments/halfcheetah_gail.py", overrides, seeds=3, envs=envs)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0], err
    monkeypatch.setattr(train, "make_train", lambda c: c)
    c, made = throughput.build("experiments/halfcheetah_gail.py", ["updates_per_train_step=1"],
                               seeds=3, envs=256)
    assert made is c and c.updates_per_train_step == 1 and c.num_envs == 256


def test_chunk_phase_times_the_short_chunk_before_and_after_each_long_one(tmp_path):
    """chunk_phase.py: short chunk past the burn-ins, then per leg a long chunk and the short
    one again, each row naming how far the seeds had trained before it."""
    out = tmp_path / "phase.json"
    assert chunk_phase.main(["--config", "experiments/pointmass_vdi.py:smoke", "--seeds", "2",
                             "--envs", "4", "--set", "actor_burnin=30", "--set",
                             "vdi.target_period=48", "--set", "vdi.target_period_early=48",
                             "--short", "2",
                             "--long", "6", "--legs", "2", "--repeats", "2",
                             "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["leg"], r["chunk"]) for r in rows] == [(0, 2), (1, 6), (1, 2), (2, 6), (2, 2)]
    before = [r["updates_per_seed_before"] for r in rows]
    assert before[0] >= 30  # past the actor's burn-in
    # each timing starts where the one before it left: 2 short chunks (2 x 2 train steps) or one
    # long one (6) later, at 4 updates per train step (throughput.build: one per env step; the
    # refresh periods multiples of it, as vdi.validate asks)
    assert np.diff(before).tolist() == [16, 24, 16, 24]
    assert all(r["updates_per_s_per_seed"] > 0 and r["stored_per_seed_before"] > 0 for r in rows)
