"""Demonstration files (vdx/demofile.py: format, round trip, validation, selection; vdx/demos.py:
record, info, CLI).

A fake 2-D point env with the locomotion envs' physics hooks (`physics`, `observe`, `nq`, `nv`,
`previous_action`) stands in for MJX in most tests; one test records from a PointMass run
directory (load_policy and the `record --expert` CLI), one from a fixed policy on the MJX
HalfCheetah.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

import envs
from envs.core import Env, State, make_state
from vdx import demofile as F
from vdx import demos as D


# ================================================================================ fake env
class FakePoint(Env):
    """A 2-D point: qpos = position, qvel = velocity, action = acceleration in [-1, 1]^2.

    obs = (position, velocity) [+ previous action]; reward = -|position|; the episode terminates
    when the point leaves the box |x| <= `bound` (so lengths vary), else at `episode_length`.
    """

    nq = 2
    nv = 2

    def __init__(self, episode_length: int = 12, bound: float = 1.0, previous_action: bool = False):
        self.episode_length = int(episode_length)
        self.bound = float(bound)
        self.previous_action = bool(previous_action)

    @property
    def action_size(self) -> int:
        return 2

    def _observation(self, qpos, qvel, previous_action):
        parts = [qpos, qvel] + ([previous_action] if self.previous_action else [])
        return jnp.concatenate(parts).astype(jnp.float32)

    observe = _observation

    def physics(self, state: State):
        return state.data["qpos"], state.data["qvel"]

    def reset(self, key) -> State:
        key, sub = jax.random.split(key)
        qpos = jax.random.uniform(sub, (2,), jnp.float32, -0.5, 0.5)
        qvel = jnp.zeros(2, jnp.float32)
        data = {"qpos": qpos, "qvel": qvel}
        empty = jnp.zeros(0, jnp.float32)
        return make_state(data, self._observation(qpos, qvel, jnp.zeros(2, jnp.float32)), empty,
                          empty, key)

    def step(self, state: State, action) -> State:
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        qvel = state.data["qvel"] + 0.1 * action
        qpos = state.data["qpos"] + 0.1 * qvel
        steps = state.step_count + 1
        out = jnp.any(jnp.abs(qpos) > self.bound)
        done = jnp.logical_or(out, steps >= self.episode_length).astype(jnp.float32)
        empty = jnp.zeros(0, jnp.float32)
        return make_state({"qpos": qpos, "qvel": qvel}, self._observation(qpos, qvel, action), empty,
                          empty, state.key, reward=-jnp.linalg.norm(qpos), done=done,
                          terminated=out.astype(jnp.float32), step_count=steps)


envs.register("FakePoint", FakePoint)


class Hookless(FakePoint):
    """The same point without the physics hooks (like PointMass or the Fetch envs)."""

    physics = None
    observe = None


def push_right(obs, goal):
    """A fixed policy: accelerate towards +x (leaves the box within 12 steps from some starts)."""
    del goal
    return jnp.array([1.0, 0.3], jnp.float32) + 0.0 * obs[:2]


@pytest.fixture(scope="module")
def recorded():
    env = FakePoint(episode_length=12, bound=0.6)
    return D.record(env, push_right, 5, jax.random.key(0), env_name="FakePoint",
                    env_kwargs={"episode_length": 12, "bound": 0.6}, source="test push_right")


@pytest.fixture
def saved(recorded, tmp_path):
    return F.save(recorded, tmp_path / "demos.npz")


def one_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message, message
    return message


# ================================================================================ record
def test_record_matches_a_step_by_step_rollout(recorded):
    env = FakePoint(episode_length=12, bound=0.6)
    assert recorded.obs.shape == (5, 12, 4) and recorded.actions.shape == (5, 12, 2)
    assert recorded.qpos.shape == (5, 13, 2) and recorded.qvel.shape == (5, 13, 2)
    assert recorded.obs.dtype == np.float32 and recorded.lengths.dtype == np.int32
    step = jax.jit(env.step)
    keys = jax.random.split(jax.random.key(0), 5)
    lengths = []
    for b in range(5):
        state = env.reset(keys[b])
        rewards = []
        for t in range(12):
            np.testing.assert_allclose(recorded.obs[b, t], state.obs, rtol=1e-6)
            np.testing.assert_allclose(recorded.qpos[b, t], state.data["qpos"], rtol=1e-6)
            state = step(state, push_right(state.obs, state.desired_goal))
            rewards.append(float(state.reward))
            if float(state.done) > 0:
                break
        n = t + 1
        lengths.append(n)
        assert recorded.lengths[b] == n
        # the final physical state sits at index length, padding after it is zero
        np.testing.assert_allclose(recorded.qpos[b, n], state.data["qpos"], rtol=1e-6)
        np.testing.assert_allclose(recorded.qvel[b, n], state.data["qvel"], rtol=1e-6)
        np.testing.assert_allclose(recorded.rewards[b, :n], rewards, rtol=1e-6)
        np.testing.assert_allclose(recorded.returns[b], sum(rewards), rtol=1e-5)
        assert not recorded.obs[b, n:].any() and not recorded.actions[b, n:].any()
        assert not recorded.rewards[b, n:].any() and not recorded.qpos[b, n + 1:].any()
        np.testing.assert_array_equal(recorded.actions[b, :n], np.tile(np.float32([1.0, 0.3]), (n, 1)))
    assert min(lengths) < 12 and max(lengths) == 12, lengths  # terminations and time limits


def test_record_is_deterministic_and_independent_of_chunking(recorded):
    env = FakePoint(episode_length=12, bound=0.6)
    kwargs = dict(env_name="FakePoint", env_kwargs={"episode_length": 12, "bound": 0.6},
                  source="test push_right")
    seen = []
    chunked = D.record(env, push_right, 5, jax.random.key(0), chunk_size=2,
                       progress=lambda done, total: seen.append((done, total)), **kwargs)
    assert F.equal(dataclasses.replace(chunked, created=recorded.created), recorded)
    assert seen == [(2, 5), (4, 5), (5, 5)]
    other = D.record(env, push_right, 5, jax.random.key(1), **kwargs)
    assert not np.array_equal(other.obs, recorded.obs)


def test_record_max_steps_cuts_episodes():
    env = FakePoint(episode_length=50, bound=100.0)
    demos = D.record(env, push_right, 2, jax.random.key(3), max_steps=7)
    assert demos.obs.shape[1] == 7 and demos.qpos.shape[1] == 8
    np.testing.assert_array_equal(demos.lengths, [7, 7])
    assert demos.env_name == "FakePoint" and demos.env_kwargs == {}


# ================================================================================ round trip
def test_save_load_bit_identical(recorded, saved):
    loaded = F.load(saved)
    assert F.equal(loaded, recorded)
    for field in F.ARRAY_FIELDS:
        a, b = getattr(loaded, field), getattr(recorded, field)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
    assert loaded.env_name == "FakePoint" and loaded.env_kwargs == {"episode_length": 12,
                                                                    "bound": 0.6}
    assert loaded.source == "test push_right" and loaded.format_version == F.FORMAT_VERSION
    assert loaded.path == str(saved)
    # saving what was loaded writes the same content again
    again = F.load(F.save(loaded, os.path.join(os.path.dirname(saved), "again.npz")))
    assert F.equal(again, recorded)
    assert not [f for f in os.listdir(os.path.dirname(saved)) if ".tmp-" in f]


# ================================================================================ validation
def _raw(path) -> dict:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _write(path, raw: dict):
    with open(path, "wb") as f:
        np.savez(f, **raw)
    return str(path)


def _nan_at(field, index):
    def edit(raw):
        raw[field] = raw[field].copy()
        raw[field][index] = np.nan
    return edit


def _set(field, value):
    def edit(raw):
        raw[field] = value(raw[field]) if callable(value) else value
    return edit


def _drop(field):
    def edit(raw):
        del raw[field]
    return edit


# (case, edit of the saved fields, fragments the one-line error must contain)
MALFORMED = [
    *[(f"missing_{f}", _drop(f), [f"missing field '{f}'", "accepted"])
      for f in F.ARRAY_FIELDS + F.META_FIELDS],
    ("missing_format_version", _drop("format_version"), ["'format_version'", "accepted: 1"]),
    ("not_demonstrations", _drop("format"), ["not a vdx demonstration file", "'format'"]),
    ("wrong_format", _set("format", np.array("gail")), ["'format'='gail'", "accepted"]),
    ("wrong_version", _set("format_version", np.array(2, np.int32)),
     ["'format_version'=2 is not supported", "accepted: 1"]),
    ("obs_int", _set("obs", lambda x: x.astype(np.int32)), ["'obs'", "int32", "float32"]),
    ("actions_float16", _set("actions", lambda x: x.astype(np.float16)),
     ["'actions'", "float16", "float32"]),
    ("lengths_float", _set("lengths", lambda x: x.astype(np.float32)),
     ["'lengths'", "float32", "integers"]),
    ("obs_2d", _set("obs", lambda x: x[:, :, 0]), ["'obs'", "(5, 12)", "(B, T, Do)"]),
    ("actions_wrong_B", _set("actions", lambda x: x[:3]), ["'actions'", "(3, 12, 2)", "B=5"]),
    ("qpos_T_not_T_plus_1", _set("qpos", lambda x: x[:, :12]),
     ["'qpos'", "(5, 12, 2)", "(B, T+1, nq)", "T=12"]),
    ("rewards_wrong_T", _set("rewards", lambda x: x[:, :5]), ["'rewards'", "(5, 5)", "T=12"]),
    ("returns_2d", _set("returns", lambda x: x[:, None]), ["'returns'", "(B,)"]),
    ("length_beyond_T", _set("lengths", lambda x: np.where(np.arange(5) == 2, 13, x)),
     ["'lengths'", "lengths[2]=13", "T=12"]),
    ("length_zero", _set("lengths", lambda x: np.where(np.arange(5) == 0, 0, x)),
     ["'lengths'", "lengths[0]=0", "1 <= length"]),
    ("nan_obs", _nan_at("obs", (1, 0, 2)), ["'obs'", "not finite", "[1, 0]"]),
    ("nan_actions", _nan_at("actions", (0, 3, 1)), ["'actions'", "not finite", "[0, 3]"]),
    ("inf_rewards", _set("rewards", lambda x: np.where(np.arange(12) == 0, np.inf, x)),
     ["'rewards'", "not finite", "[0, 0]"]),
    ("nan_qvel", _nan_at("qvel", (4, 1, 0)), ["'qvel'", "not finite", "[4, 1]"]),
    ("nan_returns", _nan_at("returns", 3), ["'returns'", "not finite", "[3]"]),
    ("returns_not_sum", _set("returns", lambda x: x + 1.0), ["'returns'", "sum(rewards"]),
    ("env_kwargs_not_json", _set("env_kwargs", np.array("{oops")), ["'env_kwargs'", "JSON"]),
    ("env_kwargs_list", _set("env_kwargs", np.array("[1, 2]")), ["'env_kwargs'", "JSON object"]),
    ("env_name_not_string", _set("env_name", np.array([1, 2])), ["'env_name'", "a string"]),
    ("unknown_env", _set("env_name", np.array("NoSuchEnv")),
     ["'env_name'='NoSuchEnv'", "not a registered env", "FakePoint"]),
    ("bad_env_kwargs", _set("env_kwargs", np.array('{"wheels": 4}')),
     ["'env_kwargs'", "wheels", "FakePoint"]),
    ("obs_size_of_another_env", _set("env_kwargs",
                                     np.array('{"previous_action": true, "bound": 0.6}')),
     ["'obs'", "size 4", "observes 6"]),
    ("obs_not_from_qpos", _set("obs", lambda x: x + np.float32(0.5)),
     ["'obs'", "[0, 0]", "differs", "qpos/qvel"]),
    ("qpos_size_of_another_model", _set("qpos", lambda x: np.concatenate([x, x], axis=2)),
     ["'qpos'", "size 4", "size 2"]),
]


@pytest.mark.parametrize("case, edit, fragments", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_file_gives_one_line_error(saved, tmp_path, case, edit, fragments):
    raw = _raw(saved)
    edit(raw)
    path = _write(tmp_path / f"{case}.npz", raw)
    with pytest.raises(F.DemoError) as excinfo:
        F.load(path)
    message = one_line_error(excinfo)
    assert message.startswith(f"{path}: "), message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_unreadable_files_give_one_line_errors(saved, tmp_path):
    cases = {}
    text = tmp_path / "notes.npz"
    text.write_text("obs, actions\n1, 2\n")
    cases[str(text)] = "not an npz archive"
    npy = tmp_path / "array.npz"
    with open(npy, "wb") as f:
        np.save(f, np.zeros(3))
    cases[str(npy)] = "a .npy array"
    truncated = tmp_path / "truncated.npz"
    data = open(saved, "rb").read()
    truncated.write_bytes(data[:len(data) // 2])
    cases[str(truncated)] = "truncated or damaged npz"
    pickled = tmp_path / "pickled.npz"
    raw = _raw(saved)
    raw["source"] = np.array([{"a": 1}], dtype=object)
    with open(pickled, "wb") as f:
        np.savez(f, **raw)
    cases[str(pickled)] = "pickled objects"
    cases[str(tmp_path / "absent.npz")] = "no such file"
    cases[str(tmp_path)] = "is a directory"
    for path, fragment in cases.items():
        with pytest.raises(F.DemoError) as excinfo:
            F.load(path)
        message = one_line_error(excinfo)
        assert message.startswith(f"{path}: ") and fragment in message, message
        assert "accepted" in message, message


def test_float64_accepted_and_converted(saved, tmp_path):
    raw = _raw(saved)
    raw["obs"] = raw["obs"].astype(np.float64)
    raw["lengths"] = raw["lengths"].astype(np.int64)
    loaded = F.load(_write(tmp_path / "f64.npz", raw))
    assert loaded.obs.dtype == np.float32 and loaded.lengths.dtype == np.int32
    np.testing.assert_array_equal(loaded.obs, _raw(saved)["obs"])


def test_save_refuses_malformed_demonstrations(recorded, tmp_path):
    bad = dataclasses.replace(recorded, lengths=recorded.lengths + 100)
    with pytest.raises(F.DemoError, match="lengths"):
        F.save(bad, tmp_path / "bad.npz")
    assert not os.listdir(tmp_path)


def test_subset_and_filter_returns(recorded):
    best = int(np.argmax(recorded.returns))
    kept = F.filter_returns(recorded, float(recorded.returns[best]))
    assert kept.num_trajectories == 1 and kept.max_length == recorded.max_length
    np.testing.assert_array_equal(kept.obs[0], recorded.obs[best])
    np.testing.assert_array_equal(kept.qpos[0], recorded.qpos[best])
    reordered = F.subset(recorded, [3, 1])
    np.testing.assert_array_equal(reordered.lengths, recorded.lengths[[3, 1]])
    with pytest.raises(F.DemoError) as excinfo:
        F.filter_returns(recorded, 1.0)
    assert "min_return=1 keeps no trajectory" in one_line_error(excinfo)
    with pytest.raises(F.DemoError) as excinfo:
        F.subset(recorded, [5])
    assert "0 .. 4" in one_line_error(excinfo)


# ================================================================================ selection
def _synthetic(B=3, T=1000, lengths=None):
    """Demonstrations whose obs[b, t] = (b, t, 0) and actions[b, t] = (b, t + 0.5): every selected
    entry names its own indices."""
    b, t = np.meshgrid(np.arange(B), np.arange(T), indexing="ij")
    obs = np.stack([b, t, np.zeros_like(t)], axis=-1).astype(np.float32)
    actions = np.stack([b, t + 0.5], axis=-1).astype(np.float32)
    lengths = np.full(B, T, np.int32) if lengths is None else np.asarray(lengths, np.int32)
    rewards = np.ones((B, T), np.float32)
    return F.Demonstrations(obs=obs, actions=actions, rewards=rewards, lengths=lengths,
                            qpos=np.zeros((B, T + 1, 0), np.float32),
                            qvel=np.zeros((B, T + 1, 0), np.float32),
                            returns=lengths.astype(np.float32), env_name="Synthetic",
                            env_kwargs={}, source="test", created="now")


AUTHORS_50 = [10, 30, 50, 70, 90, 110, 130, 150, 170, 190, 210, 230, 250, 270, 290, 310, 330, 350,
              370, 390, 410, 430, 450, 470, 490, 510, 530, 550, 570, 590, 610, 630, 650, 670, 690,
              710, 730, 750, 770, 790, 810, 830, 850, 870, 890, 910, 930, 950, 970, 990]


def test_select_authors_halfcheetah_states():
    demos = _synthetic()
    states = F.select(demos, **F.AUTHORS_HALFCHEETAH)
    assert states.shape == (50, 3)
    assert states[:, 1].tolist() == AUTHORS_50 and not states[:, 0].any()
    np.testing.assert_array_equal(states, demos.obs[0, 10::20])  # the authors' expression
    np.testing.assert_array_equal(F.select(demos), states)  # the defaults are the authors'
    idx = F.selection_indices(demos, **F.AUTHORS_HALFCHEETAH)
    assert idx[:, 1].tolist() == AUTHORS_50 and not idx[:, 0].any()


def test_select_authors_humanoid_state_action_pairs():
    demos = _synthetic()
    pairs = F.select(demos, **F.AUTHORS_HUMANOID)
    assert pairs.shape == (50, 5)
    assert pairs[:, 1].tolist() == [t + 1 for t in AUTHORS_50]  # s_{t+1}
    assert pairs[:, 4].tolist() == [t + 0.5 for t in AUTHORS_50]  # a_t
    authors = np.concatenate([demos.obs[0, 11::20], demos.actions[0, 10:-1:20]], axis=-1)
    np.testing.assert_array_equal(pairs, authors)


def test_select_several_trajectories_every_and_offset():
    demos = _synthetic(B=3, T=30, lengths=[30, 17, 25])
    states = F.select(demos, trajectories=(2, 1), every=7, offset=3)
    assert states[:, :2].tolist() == [[2, 3], [2, 10], [2, 17], [2, 24], [1, 3], [1, 10]]
    pairs = F.select(demos, trajectories=(1,), every=5, offset=1, variant="states+previous_action")
    # t + 1 must be a stored step of the 17-step trajectory: t = 1, 6, 11 (16 would need s_17)
    assert pairs[:, 1].tolist() == [2, 7, 12] and pairs[:, 4].tolist() == [1.5, 6.5, 11.5]
    everything = F.select(demos, trajectories=None, every=1, offset=0)
    assert everything.shape == (30 + 17 + 25, 3)


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(trajectories=(3,)), ["trajectories=(3,)", "out of range", "0 .. 2"]),
    (dict(trajectories=(0, -1)), ["out of range at -1", "0 .. 2"]),
    (dict(trajectories=()), ["trajectories=()", "selects nothing"]),
    (dict(offset=17, trajectories=(1,)), ["offset=17", "trajectory 1", "length 17", "offset < 17"]),
    (dict(offset=16, trajectories=(1,), variant="states+previous_action"),
     ["offset=16", "offset < 16"]),
    (dict(offset=-1), ["offset=-1", ">= 0"]),
    (dict(every=0), ["every=0", ">= 1"]),
    (dict(every=2.5), ["every=2.5", "integer"]),
    (dict(variant="actions"), ["variant='actions'", "'states+previous_action'"]),
])
def test_select_out_of_range_gives_one_line_error(kwargs, fragments):
    demos = _synthetic(B=3, T=30, lengths=[30, 17, 25])
    with pytest.raises(F.DemoError) as excinfo:
        F.select(demos, **kwargs)
    message = one_line_error(excinfo)
    assert message.startswith("demonstrations: "), message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_select_derives_any_variant_from_qpos(recorded):
    """States from env.observe(qpos, qvel, previous action) in another variant of the same
    physics: the previous-action env adds a_{t-1} (for s_{t+1}: a_t), without a second copy."""
    plain, with_action = FakePoint(), FakePoint(previous_action=True)
    b = int(np.argmax(recorded.lengths))
    n = int(recorded.lengths[b])
    kw = dict(trajectories=(b,), every=3, offset=1)
    t = np.arange(1, n, 3)
    derived = F.select(recorded, env=plain, **kw)
    np.testing.assert_allclose(derived, recorded.obs[b, t], rtol=1e-6)  # its own variant
    augmented = F.select(recorded, env=with_action, **kw)
    expected = np.concatenate([recorded.obs[b, t], recorded.actions[b, t - 1]], axis=1)
    np.testing.assert_allclose(augmented, expected, rtol=1e-6)
    t = np.arange(1, n - 1, 3)
    pairs = F.select(recorded, env=with_action, variant="states+previous_action", **kw)
    expected = np.concatenate([recorded.qpos[b, t + 1], recorded.qvel[b, t + 1],
                               recorded.actions[b, t]], axis=1)
    np.testing.assert_allclose(pairs, expected, rtol=1e-6)
    np.testing.assert_allclose(F.select(recorded, env=plain, variant="states+previous_action",
                                        **kw), expected, rtol=1e-6)  # appended by select
    first = F.select(recorded, env=with_action, trajectories=(0,), every=100, offset=0)
    assert first.shape == (1, 6) and not first[0, 4:].any()  # no action before the first step


def test_load_states_resolves_a_config_selection(saved, recorded):
    states = F.load_states(saved, FakePoint(previous_action=True), trajectories=(0, 1), every=5,
                           offset=2, variant="states+previous_action")
    expected = F.select(recorded, trajectories=(0, 1), every=5, offset=2,
                        variant="states+previous_action")
    np.testing.assert_allclose(states, expected, rtol=1e-6)
    own = F.load_states(saved, FakePoint(previous_action=True), variant="states", offset=0)
    assert own.shape == (recorded.lengths[0] // 20 + 1, 6) and not own[0, 4:].any()
    assert F.load_states(saved, FakePoint(), offset=0).shape == (1, 4)
    with pytest.raises(F.DemoError) as excinfo:
        F.load_states(saved, FakePoint(), trajectories=(0,), offset=50)
    assert "offset=50 selects no step" in one_line_error(excinfo)
    with pytest.raises(F.DemoError) as excinfo:
        F.load_states(saved, Hookless(), offset=0)
    assert "'qpos' has size 2 but the config's env Hookless" in one_line_error(excinfo)
    hookless = D.record(Hookless(), push_right, 2, jax.random.key(0))
    assert hookless.nq == hookless.nv == 0  # recorded without a physical state


def test_record_rejects_a_policy_of_the_wrong_action_size():
    with pytest.raises(F.DemoError) as excinfo:
        D.record(FakePoint(), lambda obs, goal: jnp.zeros(3), 2, jax.random.key(0))
    assert "returns (3,)" in one_line_error(excinfo) and "of shape (2,)" in str(excinfo.value)


def test_select_with_incompatible_env_gives_one_line_error(recorded):
    class Wider(FakePoint):
        nq = 3

    with pytest.raises(F.DemoError) as excinfo:
        F.select(recorded, env=Wider())
    assert "'qpos' has size 2" in one_line_error(excinfo)
    with pytest.raises(F.DemoError) as excinfo:
        F.select(recorded, env=Hookless())
    assert "no physics/observe hooks" in one_line_error(excinfo)


def test_select_pairs_for_behaviour_cloning(recorded):
    states, actions = F.select_pairs(recorded)
    total = int(recorded.lengths.sum())
    assert states.shape == (total, 4) and actions.shape == (total, 2)
    first = int(recorded.lengths[0])
    np.testing.assert_array_equal(states[:first], recorded.obs[0, :first])
    np.testing.assert_array_equal(actions[first:first + 3], recorded.actions[1, :3])
    states, actions = F.select_pairs(recorded, trajectories=(1,), every=4, offset=2,
                                     env=FakePoint(previous_action=True))
    t = np.arange(2, int(recorded.lengths[1]), 4)
    assert states.shape == (len(t), 6)
    np.testing.assert_allclose(states[:, :4], recorded.obs[1, t], rtol=1e-6)
    np.testing.assert_array_equal(states[:, 4:], recorded.actions[1, t - 1])
    np.testing.assert_array_equal(actions, recorded.actions[1, t])


def test_reobserve_into_another_variant(saved, recorded, tmp_path, capsys):
    out = str(tmp_path / "with_action.npz")
    argv = ["reobserve", str(saved), "--env", "FakePoint",
            "--env-kwargs", '{"previous_action": true, "bound": 0.6}', "--out", out]
    assert D.main(argv) == 0
    assert "obs 4 -> 6" in capsys.readouterr().err
    converted = F.load(out)  # consistent with the env it now names
    assert converted.env_kwargs == {"previous_action": True, "bound": 0.6}
    assert "re-derived from FakePoint(bound=0.6, episode_length=12)" in converted.source
    n = int(recorded.lengths[1])
    np.testing.assert_allclose(converted.obs[1, 1:n, :4], recorded.obs[1, 1:n], rtol=1e-6)
    np.testing.assert_array_equal(converted.obs[1, 1:n, 4:], recorded.actions[1, :n - 1])
    assert not converted.obs[1, 0, 4:].any() and not converted.obs[1, n:].any()
    for field in ("actions", "rewards", "lengths", "qpos", "qvel", "returns"):
        assert getattr(converted, field).tobytes() == getattr(recorded, field).tobytes(), field
    bad = ["reobserve", str(saved), "--env", "FakePoint", "--env-kwargs", "[1]", "--out",
           str(tmp_path / "x.npz")]
    assert D.main(bad) == 2
    assert "--env-kwargs='[1]'" in capsys.readouterr().err
    assert D.main(["reobserve", str(saved), "--env", "Nope", "--out",
                   str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'Nope' is not a registered env" in err, err
    assert not os.path.exists(tmp_path / "x.npz")


# ================================================================================ info / CLI
def test_info_output(saved, recorded, capsys):
    assert D.main(["info", str(saved), "--trajectories", "--check-env"]) == 0
    out = capsys.readouterr().out
    r = recorded.returns
    assert f"file: {saved}" in out
    assert "env: FakePoint(bound=0.6, episode_length=12)" in out
    assert "source: test push_right" in out
    assert out.strip().splitlines()[-1].startswith(  # a passed check says so
        "check-env: passed: env FakePoint(bound=0.6, episode_length=12) takes the file")
    assert "trajectories: 5 (padded to T=12 steps" in out
    lengths = recorded.lengths
    assert (f"lengths: min {lengths.min()} mean {lengths.mean():.1f} max {lengths.max()}"
            in out)
    assert f"returns: min {r.min():.1f} mean {r.mean():.1f} max {r.max():.1f}" in out
    assert "sizes: obs 4, action 2, qpos 2, qvel 2" in out
    assert f"  trajectory 4: length {lengths[4]}, return {r[4]:.1f}" in out


def test_cli_bad_input_exits_2_with_one_line(saved, tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_text("hello")
    cases = [
        (["info", str(bad)], "not an npz archive"),
        (["info", str(tmp_path / "none.npz")], "no such file"),
        (["record", "--expert", str(tmp_path), "--episodes", "0", "--out", "x.npz"],
         "--episodes=0"),
        (["record", "--expert", str(tmp_path / "nope"), "--episodes", "2", "--out",
          str(tmp_path / "o.npz")], "no such directory"),
        (["record", "--expert", str(tmp_path), "--episodes", "2", "--out",
          str(tmp_path / "o.npz")], "not a run directory"),
        (["record", "--expert", str(tmp_path), "--episodes", "2", "--out", str(saved)],
         "exists"),
        (["record", "--expert", str(tmp_path), "--episodes", "2", "--out", "o.h5"],
         "ending in .npz"),
        (["record", "--episodes", "two"], "vdx.demos: error:"),
        (["frobnicate"], "vdx.demos: error:"),
    ]
    for argv, fragment in cases:
        try:
            code = D.main(argv)
        except SystemExit as e:  # argparse's own errors
            code = e.code
        err = capsys.readouterr().err.strip()
        assert code == 2, (argv, err)
        assert len(err.splitlines()) == 1 and fragment in err, (argv, err)
        assert err.startswith("vdx.demos: error: "), err
    assert sorted(os.listdir(tmp_path)) == ["bad.npz", "demos.npz"]  # nothing written


# ================================================================================ experts
@pytest.fixture(scope="module")
def pointmass_run(tmp_path_factory):
    """A PointMass TD3 run directory as vdx.run writes it (config.json, checkpoints/<step>/),
    holding the initial state with every float leaf of the learner shifted by +0.05, saved as
    step 7: what load_policy restores must be that policy, not a fresh init. (No training:
    compiling a train chunk costs ~30 s on a cold 2-core CPU and adds nothing to what
    load_policy reads.)"""
    workdir = str(tmp_path_factory.mktemp("pm_run") / "run")
    shift = lambda x: x + 0.05 if jnp.issubdtype(x.dtype, jnp.floating) else x  # noqa: E731
    return _saved_run("experiments/pointmass_td3.py:smoke", workdir, 7, shift)


def _saved_run(config_file: str, workdir: str, step: int, change=None):
    """(workdir, trainer, state): a run directory as vdx.run writes it (config.json,
    checkpoints/<step>/) holding the initial state of `config_file`, its learner's leaves passed
    through `change` when given; no training."""
    from vdx import checkpoint as ckpt_lib
    from vdx import checks, cli, train
    from vdx import logging as log_lib
    os.makedirs(workdir)
    config = cli.parse_args(["--config", config_file, "--workdir", workdir])[0]
    trainer = train.make_train(config, checks.make_env(config))
    state = train.init_seeds(trainer)
    if change is not None:
        state = state.replace(learner=jax.tree.map(change, state.learner))
    log_lib.write_config(workdir, config)
    checkpointer = ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints"))
    try:
        checkpointer.save(step, state, config=config, wall_seconds=0.0, metrics_lines=0)
    finally:
        checkpointer.close()
    return workdir, trainer, state


def test_load_policy_and_record_cli(pointmass_run, tmp_path, capsys):
    run_dir, trainer, saved_state = pointmass_run
    config, env, policy_fn = D.load_policy(run_dir)
    assert config.env_name == "PointMass" and "step 7" in policy_fn.description
    from vdx import train
    reference = train.seed_policy(trainer, saved_state, 0)
    obs, goal = jnp.array([0.3, -0.2]), jnp.array([-0.5, 0.4])
    np.testing.assert_array_equal(policy_fn(obs, goal), reference(obs, goal))
    fresh = train.seed_policy(trainer, train.init_seeds(trainer), 0)
    assert not np.allclose(policy_fn(obs, goal), fresh(obs, goal))  # restored, not re-initialised
    out = str(tmp_path / "pm.npz")
    argv = ["record", "--expert", run_dir, "--episodes", "3", "--out", out,
            "--seed", "5", "--chunk-size", "2", "--min-return=-1e9"]
    assert D.main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == out
    assert "3/3 episodes" in captured.err and "wrote" in captured.err
    assert "3/3 episodes have return >= -1e+09" in captured.err
    demos = F.load(out)  # validated against the named env, PointMass
    assert demos.env_name == "PointMass" and demos.num_trajectories == 3
    assert (demos.nq, demos.nv) == F.env_nq_nv(env)
    assert run_dir in demos.source and "reset seed 5" in demos.source
    # the actions are the restored deterministic policy's on the stored observations; the goal is
    # not stored, so recompute it from the same reset keys
    keys = jax.random.split(jax.random.key(5), 3)
    goals = np.stack([np.asarray(env.reset(k).desired_goal) for k in keys])
    n = int(demos.lengths[0])
    expected = jax.vmap(reference, in_axes=(0, None))(demos.obs[0, :n], goals[0])
    np.testing.assert_allclose(demos.actions[0, :n], expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(F.DemoError) as excinfo:
        D.load_policy(run_dir, seed_index=1)
    assert "--seed-index=1" in one_line_error(excinfo)
    other = str(tmp_path / "c.npz")
    for physics in ("mujoco", "mjx"):  # PointMass has no physics setting
        assert D.main(argv[:5] + ["--out", other, "--physics", physics]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"--physics {physics}: env PointMass has no physics setting" in err
        assert not os.path.exists(other)


def test_evaluate_checkpoint_repeats_the_evaluation_of_the_saved_state(pointmass_run, tmp_path,
                                                                      capsys):
    """benchmarks/evaluate_checkpoint.py (on `vdx.loop.restore_run`, shared with load_policy and
    vdx.render): every seed's evaluation of the checkpoint's state with the run's own keys of
    its step; one-line exit 2 for a folder that is not a run."""
    sys.path.insert(0, os.path.join(REPO, "benchmarks"))
    import evaluate_checkpoint
    from vdx import loop, train
    run_dir, trainer, saved_state = pointmass_run
    out = tmp_path / "evals.jsonl"
    assert evaluate_checkpoint.main([run_dir, "--episodes", "3", "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == record
    assert record["step"] == 7
    config = trainer.config.copy_and_resolve_references()
    config.eval_episodes = 3
    keys = loop.eval_keys(config, 7, config.num_seeds)
    reference = jax.vmap(train.make_train(config, trainer.env).evaluate)(saved_state, keys)
    assert len(record["eval_return"]) == config.num_seeds
    np.testing.assert_allclose(record["eval_return"], reference["eval_return"], rtol=1e-5,
                               atol=1e-6)
    assert evaluate_checkpoint.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("evaluate_checkpoint: error: ")
    assert "not a run directory" in err


def test_evaluate_checkpoint_along_a_demonstration_file(tmp_path, capsys):
    """--along: a VDI run's evaluation metrics (demo distance, the value check) along a file's
    trajectory, equal to the learner's hook on the same states; one-line exit 2 for a learner
    without one, a trajectory out of range and a file of another observation size."""
    sys.path.insert(0, os.path.join(REPO, "benchmarks"))
    import evaluate_checkpoint
    from vdx import train

    def saved_run(config_file, name):
        return _saved_run(config_file, str(tmp_path / name), 3)

    run_dir, trainer, state = saved_run("experiments/pointmass_vdi.py:smoke", "vdi")
    path = os.path.join(REPO, "demos", "pointmass_path.npz")
    assert evaluate_checkpoint.main([run_dir, "--along", path, "--skip", "2"]) == 0
    (row,) = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert (row["step"], row["along"], row["trajectory"]) == (3, path, 0)
    demos = F.load(path, check_env=False)
    obs = np.asarray(demos.obs[0, 2:int(demos.lengths[0])], np.float32)[None]
    reference = jax.vmap(trainer.learner.evaluate, in_axes=(0, None))(
        state.learner, train.episode_record(obs, np.ones(obs.shape[:2], np.float32),
                                            np.zeros(1, np.float32)))
    assert len(row["eval_q_value"]) == trainer.config.num_seeds
    for name in ("eval_demo_distance", "eval_q_value", "eval_q_fixed_point"):
        np.testing.assert_allclose(row[name], reference[name], rtol=1e-5, atol=1e-6)
    td3_dir, _, _ = saved_run("experiments/pointmass_td3.py:smoke", "td3")
    other = os.path.join(REPO, "demos", "halfcheetah_nonexploitable_smoke.npz")
    for argv, needle in [([td3_dir, "--along", path], "accepted: a run of vdi, bc or gail"),
                         ([run_dir, "--along", path, "--trajectories", "5"], "--trajectories [5]"),
                         ([run_dir, "--along", other], "observations of size 16"),
                         ([run_dir, "--along", path, "--episodes", "3"], "--episodes with --along"),
                         ([run_dir, "--skip", "2"], "without --along")]:
        assert evaluate_checkpoint.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith("evaluate_checkpoint: error: ") and needle in err


def test_record_on_locomotion_env(tmp_path):
    """Records a fixed policy on the MJX HalfCheetah and reads it back bit-identical; the stored
    observations are what the env observes in qpos/qvel, and another variant derives from them."""
    env = envs.make("HalfCheetah")
    policy = lambda obs, goal: 0.5 * jnp.sin(jnp.arange(env.action_size, dtype=jnp.float32))
    demos = D.record(env, policy, 2, jax.random.key(0), env_name="HalfCheetah", max_steps=20,
                     source="fixed sine action")
    assert demos.qpos.shape == (2, 21, env.nq) and demos.qvel.shape == (2, 21, env.nv)
    np.testing.assert_array_equal(demos.lengths, [20, 20])
    loaded = F.load(F.save(demos, tmp_path / "cheetah.npz"))  # check_env: named env, observe
    assert F.equal(loaded, demos)
    # the non-exploitable variant from the same file: the 17-D obs without index 8 (qvel[0])
    states = F.load_states(tmp_path / "cheetah.npz", envs.make("HalfCheetah-NonExploitable"),
                           every=5, offset=2)
    np.testing.assert_allclose(states, np.delete(demos.obs[0, 2::5], 8, axis=1), rtol=1e-6)
