"""vdx/brax_ppo.py: the brax Env adapter keeps the vdx env's dynamics, and `vdx.demos record`
takes a brax PPO run (same file format, same validation), recording its deterministic policy."""
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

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
