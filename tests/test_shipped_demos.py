"""The expert demonstrations shipped in demos/ (issue 22): each validates against the env it names,
meets its expert target on every trajectory, and its stored rewards are the standard reward of
its recorded physics (Humanoid: its transitions are the model's RK4, not the Euler its expert
trained on); the VDI config that names it selects its 50 states from it."""

from __future__ import annotations

import os

import jax
import numpy as np
import pytest
from conftest import REPO

import envs
from vdx import checks, cli, demofile
from vdx.agents import imitation

# file -> (env, full episode length, minimum return of every trajectory, the config naming it)
SHIPPED = {
    "demos/halfcheetah_nonexploitable.npz": ("HalfCheetah-NonExploitable", 1000, 6000.0,
                                             "experiments/halfcheetah_vdi.py"),
    "demos/humanoid_nonexploitable.npz": ("Humanoid-NonExploitable", 1000, 5000.0,
                                          "experiments/humanoid_vdi.py"),
}
HALFCHEETAH_DT = 0.05  # 5 frames of 0.01 s (gymnasium v5)


@pytest.mark.parametrize("path", sorted(SHIPPED))
def test_shipped_demonstrations_validate_and_meet_the_expert_target(path):
    env_name, length, min_return, _ = SHIPPED[path]
    demos = demofile.load(os.path.join(REPO, path))  # validates against the env it names
    assert demos.env_name == env_name
    assert demos.num_trajectories >= 16  # Figure 3's largest GAIL selection is 16 x 50
    assert np.all(demos.lengths == length), demos.lengths  # full episodes
    if env_name.startswith("Humanoid"):  # no fall (this variant does not end an episode there)
        z = demos.qpos[:, :, 2]  # every state of the full episodes: torso height in (1, 2)
        assert np.all((z > 1.0) & (z < 2.0)), (z.min(), z.max())
    assert np.all(demos.returns >= min_return), demos.returns
    np.testing.assert_allclose(demos.returns, demos.rewards.sum(axis=1), rtol=1e-5)
    assert "expert" in demos.source or "brax PPO" in demos.source, demos.source
    assert os.path.getsize(os.path.join(REPO, path)) < 8 * 2 ** 20  # a few MB


def test_shipped_halfcheetah_rewards_are_the_standard_reward_of_its_physics():
    """reward_t = (x_{t+1} - x_t) / dt - 0.1 |a_t|^2 (gymnasium v5 HalfCheetah) from the stored
    qpos (T + 1 states per trajectory): the returns are the true reward, not a relabelled one."""
    demos = demofile.load(os.path.join(REPO, "demos/halfcheetah_nonexploitable.npz"),
                          check_env=False)
    x = demos.qpos[:, :, 0]
    reward = (x[:, 1:] - x[:, :-1]) / HALFCHEETAH_DT - 0.1 * np.sum(demos.actions ** 2, -1)
    np.testing.assert_allclose(reward, demos.rewards, atol=1e-3)


@pytest.mark.parametrize("path", sorted(SHIPPED))
def test_the_config_naming_a_shipped_file_selects_its_50_states(path):
    config, _, _ = cli.parse_args(["--config", os.path.join(REPO, SHIPPED[path][3])])
    assert config.demos.path == path
    env = checks.make_env(config)
    selected = imitation.load_demonstrations(config, env)  # the path resolved in the repository
    assert selected.states.shape[0] == 50
    assert selected.mean_return >= SHIPPED[path][2]


def test_shipped_humanoid_transitions_are_the_model_rk4_physics_not_the_experts_euler():
    """The Humanoid expert trained on `integrator="euler"` physics and was recorded on the model's
    RK4 (demos/README.md): one step of the env the file names, from each 16th stored state with
    the stored action, lands on the next stored state (qpos to 1e-3, median 3e-5 measured) with
    the stored reward (to 2e-2; the contact cost is behind the constraint solve), while Euler's
    step lands 100x further (median 5e-3) with rewards off by about 0.7. MuJoCo's C physics steps
    it here (MJX's step to 1e-4, tests/test_locomotion.py), so nothing compiles for minutes."""
    demos = demofile.load(os.path.join(REPO, "demos/humanoid_nonexploitable.npz"),
                          check_env=False)
    t = np.arange(0, 1000, 16)
    qpos, qvel, actions = demos.qpos[0, t], demos.qvel[0, t], demos.actions[0, t]
    errors = {}
    for integrator in ("rk4", "euler"):
        env = envs.make(demos.env_name, **demos.env_kwargs, physics="mujoco",
                        integrator=integrator)

        def one_step(qp, qv, a):
            state = env.step(env.reset_to(qp, qv, jax.random.key(0)), a)
            return (*env.physics(state), state.reward)

        qp1, _, reward = jax.jit(jax.vmap(one_step))(qpos, qvel, actions)
        errors[integrator] = (np.abs(np.asarray(qp1) - demos.qpos[0, t + 1]).max(axis=1),
                              np.abs(np.asarray(reward) - demos.rewards[0, t]))
    (rk4_qpos, rk4_reward), (euler_qpos, euler_reward) = errors["rk4"], errors["euler"]
    assert rk4_qpos.max() < 1e-3 and rk4_reward.max() < 2e-2, (rk4_qpos.max(), rk4_reward.max())
    assert np.median(euler_qpos) > 30 * np.median(rk4_qpos), (np.median(euler_qpos),
                                                              np.median(rk4_qpos))
    assert np.median(euler_reward) > 0.1, np.median(euler_reward)
