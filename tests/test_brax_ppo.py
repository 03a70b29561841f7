"""vdx/brax_ppo.py: the brax Env adapter keeps the vdx env's dynamics, and `vdx.demos record`
takes a brax PPO run (same file format, same validation), recording its deterministic policy."""
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from vdx import brax_ppo, demofile, demos

ENV_KWARGS = {"episode_length": 5}


def test_adapter_steps_the_vdx_env_and_reports_termination_as_done():
    env = envs.make("Hopper", **ENV_KWARGS)  # (terminates when unhealthy)
    benv = brax_ppo.brax_env(env)
    assert (benv.observation_size, benv.action_size) == (env.observation_size, env.action_size)
    key, action = jax.random.key(3), jnp.full(env.action_size, 0.5)
    s, b = env.reset(key), benv.reset(key)
    np.testing.assert_array_equal(b.obs, s.obs)
    for _ in range(3):
        s, b = env.step(s, action), benv.step(b, action)
        np.testing.assert_array_equal(b.obs, s.obs)
        assert float(b.reward) == float(s.reward) and float(b.done) == float(s.terminated)


def test_adapter_gives_the_env_ppo_actions_on_its_action_range():
    """PPO acts in [-1, 1]; Humanoid's actuators take [-0.4, 0.4] (gymnasium's action space):
    the adapter steps the env with `envs.scale_action` of PPO's action, as the trainer does."""
    env = envs.make("Humanoid-NonExploitable", physics="mujoco", previous_action=True,
                    **ENV_KWARGS)
    benv = brax_ppo.brax_env(env)
    key, action = jax.random.key(3), jnp.linspace(-1.0, 1.0, env.action_size)
    s, b = env.reset(key), benv.reset(key)
    s, b = env.step(s, 0.4 * action), benv.step(b, action)
    np.testing.assert_allclose(b.obs, s.obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(b.pipeline_state.data.previous_action, 0.4 * action, atol=1e-6)
    assert abs(float(b.reward) - float(s.reward)) < 1e-4


def _fake_run(path, env, env_kwargs=ENV_KWARGS):
    """A brax PPO run directory (of HalfCheetah with `env_kwargs`) whose checkpoint holds
    freshly initialised parameters."""
    from brax.training.acme import specs
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint
    from brax.training.agents.ppo import networks as ppo_networks

    network = ppo_networks.make_ppo_networks(
        env.observation_size, env.action_size,
        preprocess_observations_fn=running_statistics.normalize)
    k1, k2 = jax.random.split(jax.random.key(0))
    params = (running_statistics.init_state(specs.Array((env.observation_size,), jnp.float32)),
              network.policy_network.init(k1), network.value_network.init(k2))
    config = ppo_checkpoint.network_config(env.observation_size, env.action_size, True,
                                           ppo_networks.make_ppo_networks)
    ppo_checkpoint.save(str(path / brax_ppo.CHECKPOINTS), 4096, params, config)
    run = dict(env_name="HalfCheetah", env_kwargs=env_kwargs, seed=0, ppo=brax_ppo.PPO_SETTINGS,
               env_steps=4096, wall_seconds=1.0, evaluations=[])
    (path / brax_ppo.RUN_FILE).write_text(json.dumps(run))
    inference = ppo_networks.make_inference_fn(network)(params[:2], deterministic=True)
    return lambda obs: inference(obs, jax.random.key(0))[0]


def test_demos_record_takes_a_brax_ppo_run_and_the_file_round_trips(tmp_path):
    env = envs.make("HalfCheetah", **ENV_KWARGS)
    policy = _fake_run(tmp_path, env)
    out = str(tmp_path / "demos.npz")
    assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "2", "--out", out]) == 0
    d = demofile.load(out)  # the loader's validation, the env checked against the file
    assert d.env_name == "HalfCheetah" and d.env_kwargs == ENV_KWARGS
    assert d.num_trajectories == 2 and list(d.lengths) == [5, 5]
    assert "brax PPO run" in d.source and "env steps 4096" in d.source
    np.testing.assert_allclose(d.actions[0], jax.vmap(policy)(jnp.asarray(d.obs[0])), atol=1e-5)
    assert demos.main(["record", "--expert", str(tmp_path), "--seed-index", "1", "--episodes",
                       "1", "--out", str(tmp_path / "x.npz")]) == 2
    assert not os.path.exists(tmp_path / "x.npz")


def test_demos_record_on_the_other_physics(tmp_path):
    """An expert trained on MuJoCo's C physics (env setting physics="mujoco") is recorded on MJX,
    the physics the learners train on, with `--physics mjx`: the file's env settings then name no
    physics. Without the flag the run's own physics records. The two recordings of the same
    deterministic policy agree over the 5 steps (obs within 1e-3), each action the policy's on
    its own stored observation."""
    c_kwargs = {**ENV_KWARGS, "physics": "mujoco"}
    policy = _fake_run(tmp_path, envs.make("HalfCheetah", **c_kwargs), c_kwargs)
    on_mjx, on_c = str(tmp_path / "mjx.npz"), str(tmp_path / "c.npz")
    assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "1", "--out", on_mjx,
                       "--physics", "mjx"]) == 0
    assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "1", "--out",
                       on_c]) == 0
    mjx_demos, c_demos = demofile.load(on_mjx), demofile.load(on_c)
    assert mjx_demos.env_kwargs == ENV_KWARGS and c_demos.env_kwargs == c_kwargs
    np.testing.assert_allclose(mjx_demos.obs, c_demos.obs, atol=1e-3)
    for d in (mjx_demos, c_demos):
        np.testing.assert_allclose(d.actions[0], jax.vmap(policy)(jnp.asarray(d.obs[0])),
                                   atol=1e-5)


def test_demos_record_in_another_variant_of_the_run_env(tmp_path, capsys):
    """An expert trained on cheaper physics (here integrator=rk4 on HalfCheetah, whose model is
    Euler; the Humanoid expert the other way round) is recorded on the env's own with
    `--env-kwargs '{"integrator": null}'`: the file names the env without the setting. A setting
    that changes the observation, or text that is not a JSON object, is one line and no file."""
    run_kwargs = {**ENV_KWARGS, "integrator": "rk4"}
    policy = _fake_run(tmp_path, envs.make("HalfCheetah", **run_kwargs), run_kwargs)
    out = str(tmp_path / "own.npz")
    assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "1", "--out", out,
                       "--env-kwargs", '{"integrator": null}']) == 0
    d = demofile.load(out)  # validated against the env it names: HalfCheetah's own Euler
    assert d.env_kwargs == ENV_KWARGS
    np.testing.assert_allclose(d.actions[0], jax.vmap(policy)(jnp.asarray(d.obs[0])), atol=1e-5)
    bad = str(tmp_path / "bad.npz")
    for text, message in (('{"observation": "no_x_velocity"}', "observes 16-D"),
                          ('[1]', "accepted: a JSON object"), ('{x', "not valid JSON")):
        capsys.readouterr()
        assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "1", "--out", bad,
                           "--env-kwargs", text]) == 2
        errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
        assert len(errors) == 1 and message in errors[0], errors
        assert not os.path.exists(bad)
    # with --physics as well, the error names both flags
    assert demos.main(["record", "--expert", str(tmp_path), "--episodes", "1", "--out", bad,
                       "--physics", "mjx", "--env-kwargs", '{"observation": "no_x_velocity"}']) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "--physics mjx with --env-kwargs" in errors[0], errors


def test_train_init_from_takes_a_run_that_observes_and_acts_alike(tmp_path):
    """`train --init-from RUN` starts from RUN's latest checkpoint only where RUN's env observes
    and acts as the new one: HalfCheetah with another integrator does, HalfCheetah-NonExploitable
    (16-D) does not (one line, before PPO compiles)."""
    source = tmp_path / "source"
    source.mkdir()
    _fake_run(source, envs.make("HalfCheetah", **ENV_KWARGS))
    same = brax_ppo._initial_checkpoint(str(source), envs.make("HalfCheetah", integrator="rk4"))
    assert same == os.path.abspath(brax_ppo.latest_checkpoint(str(source)))
    assert same.endswith("000000004096")
    with pytest.raises(ValueError, match="observes 17-D and acts 6-D, this one 16-D"):
        brax_ppo._initial_checkpoint(str(source), envs.make("HalfCheetah-NonExploitable"))
    with pytest.raises(ValueError, match="not a brax PPO run"):
        brax_ppo._initial_checkpoint(str(tmp_path), envs.make("HalfCheetah"))
    out = tmp_path / "new"
    assert brax_ppo.main(["train", "--env", "HalfCheetah-NonExploitable", "--out", str(out),
                          "--init-from", str(source), "--timesteps", "10"]) == 2
