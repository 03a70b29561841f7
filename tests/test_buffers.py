"""Tests of vdx/buffers.py: offsets, episode boundaries, wrap-around, window, vmap, donation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from vdx import buffers as vb

INT_FIELDS = ("env", "episode", "t", "ep_len", "step", "seed")


def make_stream(num_steps, lengths, seed=0, tag=0):
    """Time-major (num_steps, B) transitions of B envs, env b drawing its episode lengths from
    lengths[b]. Fields identify each transition: env, episode (per env), t (in episode), ep_len,
    step (global insertion counter, also = add index), seed (= tag), vec (float, (2,))."""
    rng = np.random.default_rng(seed)
    B = len(lengths)
    f = {k: np.zeros((num_steps, B), np.int32) for k in INT_FIELDS}
    done = np.zeros((num_steps, B), np.float32)
    for b in range(B):
        s, ep = 0, 0
        while s < num_steps:
            L = int(rng.choice(lengths[b]))
            n = min(L, num_steps - s)
            f["env"][s:s + n, b] = b
            f["episode"][s:s + n, b] = ep
            f["t"][s:s + n, b] = np.arange(n)
            f["ep_len"][s:s + n, b] = L
            if s + L - 1 < num_steps:
                done[s + L - 1, b] = 1.0
            s, ep = s + n, ep + 1
    f["step"][:] = np.arange(num_steps)[:, None]
    f["seed"][:] = tag
    f["vec"] = np.stack([f["step"] * 10.0 + f["env"], -f["t"]], -1).astype(np.float32)
    return f, done


@jax.jit
def fill(buffer, stream, done):
    def body(buf, x):
        return vb.add(buf, x[0], x[1]), None
    return jax.lax.scan(body, buffer, (stream, done))[0]


def build(num_steps, lengths, rows, max_episode_length, seed=0):
    stream, done = make_stream(num_steps, lengths, seed)
    B = len(lengths)
    buf = vb.init({k: v[0, 0] for k, v in stream.items()}, B, rows * B, max_episode_length)
    return fill(buf, stream, done)


def sample_future(buf, seed, batch, **kw):
    return jax.device_get(jax.jit(functools.partial(vb.sample_future, batch_size=batch, **kw))(
        buf, jax.random.PRNGKey(seed)))


def check_futures(s, n_adds, J):
    """Exact checks: same env and episode, consecutive steps, horizon = min(J, steps left in the
    episode, steps stored after t)."""
    now, fut, off = s.now, s.future, s.offset
    np.testing.assert_array_equal(fut["env"], now["env"])
    np.testing.assert_array_equal(fut["episode"], now["episode"])
    np.testing.assert_array_equal(fut["t"], now["t"] + off)
    np.testing.assert_array_equal(fut["step"], now["step"] + off)
    np.testing.assert_array_equal(fut["vec"][:, 0], now["vec"][:, 0] + 10.0 * off)
    assert (fut["step"] <= n_adds - 1).all()
    expected = np.minimum(np.minimum(J, now["ep_len"] - now["t"]), n_adds - now["step"])
    np.testing.assert_array_equal(s.horizon, expected)
    assert (off >= 0).all() and (off < s.horizon).all()


def trunc_geom(gamma, T):
    p = gamma ** np.arange(T)
    return p / p.sum()


def chisq_p(offsets, probs):
    counts = np.bincount(offsets, minlength=len(probs))
    assert len(counts) == len(probs), "offset out of range"
    return stats.chisquare(counts, probs * counts.sum()).pvalue


# Long episodes (100 steps, 200 rows, wrapped twice): most starts have 6 stored steps left.
LONG = dict(num_steps=450, lengths=[[100]] * 4, rows=200, max_episode_length=100)


@pytest.mark.parametrize("distribution", ["geometric", "uniform"])
def test_offset_histogram_matches_truncated_distribution(distribution):
    gamma, K = 0.8, 6
    buf = build(**LONG)
    s = sample_future(buf, 0, 200_000, gamma=gamma, max_offset=K,
                      offset_distribution=distribution)
    check_futures(s, LONG["num_steps"], K)
    assert (s.horizon == K).mean() > 0.9
    # Conditional distribution given T (T < K: episode ends and the in-progress head).
    tested = 0
    for T in range(1, K + 1):
        sel = s.horizon == T
        if sel.sum() < 1000:
            continue
        probs = trunc_geom(gamma, T) if distribution == "geometric" else np.full(T, 1.0 / T)
        if T > 1:
            assert chisq_p(s.offset[sel], probs) > 1e-3, (T, np.bincount(s.offset[sel]))
        tested += 1
    assert tested >= 4
    if distribution == "geometric":
        np.testing.assert_array_equal(s.weight, 1.0)
    else:
        np.testing.assert_allclose(s.weight, gamma ** s.offset.astype(np.float64), rtol=1e-6)
    assert s.weight.dtype == np.float32 and s.offset.dtype == np.int32


def test_untruncated_geometric_over_whole_episode():
    # max_offset=None, gamma 0.9: horizon is the rest of the episode (up to 100 steps).
    gamma = 0.9
    buf = build(**LONG)
    s = sample_future(buf, 1, 100_000, gamma=gamma, max_offset=None)
    check_futures(s, LONG["num_steps"], LONG["max_episode_length"])
    sel = s.horizon >= 60  # P(j >= 60) ~ 2e-3: lump the tail into one bin
    off = np.minimum(s.offset[sel], 40)
    probs = trunc_geom(gamma, 1000)[:41]
    probs[40] = 1 - probs[:40].sum()
    assert chisq_p(off, probs) > 1e-3


@pytest.mark.parametrize("max_offset", [6, None])
@pytest.mark.parametrize("distribution", ["geometric", "uniform"])
def test_no_sample_crosses_episode_end_after_wraps(max_offset, distribution):
    # Per-slot lengths differ (fixed 7, 1..12, fixed 3, 5 or 20), incl. 1-step episodes;
    # 45 rows, 300 adds: the buffer wraps 6 times.
    lengths = [[7], list(range(1, 13)), [3], [5, 20]]
    n = 300
    buf = build(n, lengths, rows=45, max_episode_length=20)
    s = sample_future(buf, 2, 50_000, gamma=0.9, max_offset=max_offset,
                      offset_distribution=distribution)
    J = 20 if max_offset is None else max_offset
    check_futures(s, n, J)
    assert (s.now["step"] >= n - 45).all()
    assert set(np.unique(s.now["env"])) == {0, 1, 2, 3}
    assert (s.horizon == 1).any() and s.offset.max() == J - 1
    # T is capped by the episode end: the 3-step slot never has an offset >= 3.
    assert s.offset[s.now["env"] == 2].max() == 2


def test_final_offset_is_the_last_stored_transition_of_the_episode():
    lengths = [[7], list(range(1, 13)), [3], [5, 20]]
    n = 300
    buf = build(n, lengths, rows=45, max_episode_length=20)
    s = sample_future(buf, 3, 20_000, gamma=0.9, max_offset=None, offset_distribution="final")
    check_futures(s, n, 20)
    np.testing.assert_array_equal(s.offset, s.horizon - 1)
    np.testing.assert_array_equal(s.weight, 1.0)
    # a finished episode's final transition is its last step; an unfinished one's the newest
    finished = s.now["step"] - s.now["t"] + s.now["ep_len"] <= n
    last = np.where(finished, s.now["ep_len"] - 1, s.future["t"])
    np.testing.assert_array_equal(s.future["t"], last)
    assert finished.any() and (s.future["t"][finished] == s.now["ep_len"][finished] - 1).all()


@pytest.mark.parametrize("num_steps,max_offset", [(50, None), (250, 10)])  # before full, wrapped
def test_futures_near_head_never_point_to_unwritten_rows(num_steps, max_offset):
    # Episodes of 30..40 steps: the head is in the middle of in-progress episodes.
    B, rows, L = 3, 80, 40
    buf = build(num_steps, [list(range(30, 41))] * B, rows=rows, max_episode_length=L)
    assert int(buf.rows_filled) == min(num_steps, rows)
    s = sample_future(buf, 3, 20_000, gamma=0.95, max_offset=max_offset, window=B * 15,
                      offset_distribution="uniform")
    J = L if max_offset is None else max_offset
    check_futures(s, num_steps, J)
    head_limited = (num_steps - s.now["step"]) < np.minimum(J, s.now["ep_len"] - s.now["t"])
    assert head_limited.mean() > 0.2
    assert (s.now["step"] == num_steps - 1).any()


def test_head_bounds_futures_of_an_episode_longer_than_the_buffer():
    # Slot 0 never ends its episode (violates max_episode_length): its episode id is the same in
    # every row, so only the head bound keeps futures from wrapping into the oldest rows.
    n, rows = 50, 20
    buf = build(n, [[1000], [4]], rows=rows, max_episode_length=10)
    s = sample_future(buf, 7, 5_000, gamma=0.99, max_offset=None, offset_distribution="uniform")
    check_futures(s, n, 10)
    assert (s.horizon[s.now["env"] == 0] < 10).any()


@pytest.mark.parametrize("num_steps,window", [(173, 42), (5, 40), (173, None)])
def test_window_returns_only_recent_transitions(num_steps, window):
    B, rows = 4, 50
    buf = build(num_steps, [[9], [4], [13], [2, 30]], rows=rows, max_episode_length=25)
    recent_rows = min(rows if window is None else window // B, num_steps)
    batch = 40_000
    tr = jax.device_get(jax.jit(functools.partial(
        vb.sample_transitions, batch_size=batch, window=window))(buf, jax.random.PRNGKey(4)))
    assert tr["step"].shape == (batch,) and tr["vec"].shape == (batch, 2)
    first = num_steps - recent_rows
    assert (tr["step"] >= first).all() and (tr["step"] < num_steps).all()
    cell = (tr["step"] - first) * B + tr["env"]
    counts = np.bincount(cell, minlength=recent_rows * B)
    assert len(counts) == recent_rows * B and (counts > 0).all()
    assert stats.chisquare(counts).pvalue > 1e-3  # uniform over (row, env)
    s = sample_future(buf, 5, 5_000, gamma=0.9, max_offset=4, window=window)
    assert (s.now["step"] >= first).all()
    check_futures(s, num_steps, 4)


def test_vmapped_seed_axis_keeps_seeds_apart():
    S, B, rows, L, n = 3, 2, 30, 10, 100
    streams, dones = zip(*[make_stream(n, [[3 + i], [2 * i + 4]], seed=i, tag=i)
                           for i in range(S)])
    stream = jax.tree.map(lambda *x: np.stack(x), *streams)
    done = np.stack(dones)
    example = {k: v[:, 0, 0] for k, v in stream.items()}  # (S,) leading seed axis
    buf = jax.vmap(lambda ex: vb.init(ex, B, rows * B, L))(example)
    assert buf.data["vec"].shape == (S, rows, B, 2) and buf.head.shape == (S,)
    buf = jax.vmap(fill)(buf, stream, done)
    np.testing.assert_array_equal(vb.size(buf), [rows * B] * S)
    keys = jax.random.split(jax.random.PRNGKey(6), S)
    s = jax.device_get(jax.jit(jax.vmap(functools.partial(
        vb.sample_future, batch_size=4000, gamma=0.8, max_offset=None)))(buf, keys))
    tr = jax.device_get(jax.jit(jax.vmap(functools.partial(
        vb.sample_transitions, batch_size=4000, window=10 * B)))(buf, keys))
    for i in range(S):
        si = jax.tree.map(lambda x: x[i], s)
        assert (si.now["seed"] == i).all() and (si.future["seed"] == i).all()
        assert (tr["seed"][i] == i).all() and (tr["step"][i] >= n - 10).all()
        check_futures(si, n, L)
        # seed i's env 0 has episodes of 3 + i steps
        assert si.offset[si.now["env"] == 0].max() == 2 + i


def test_add_donated_in_place():
    B, rows = 4, 100
    stream, done = make_stream(3, [[5]] * B)
    buf = vb.init({k: v[0, 0] for k, v in stream.items()}, B, rows * B, 10)
    add = jax.jit(vb.add, donate_argnums=0)
    tr0 = {k: v[0] for k, v in stream.items()}
    hlo = add.lower(buf, tr0, done[0]).compile().as_text()
    assert "input_output_alias" in hlo
    copies = [l for l in hlo.splitlines() if " copy(" in l and f"[{rows},{B}" in l]
    assert not copies, copies  # no copy of a (rows, B, ...) array
    for s in range(3):
        old = buf
        buf = add(buf, {k: v[s] for k, v in stream.items()}, done[s])
        assert old.data["vec"].is_deleted()
    np.testing.assert_array_equal(buf.data["step"][:3], [[0] * B, [1] * B, [2] * B])
    np.testing.assert_array_equal(buf.episode_id[:4], [[0] * B] * 3 + [[-1] * B])


def test_counters_and_episode_ids():
    B, rows = 2, 6
    stream, done = make_stream(15, [[3], [1]])
    buf = vb.init({k: v[0, 0] for k, v in stream.items()}, B, rows * B + 1, 3)  # remainder dropped
    assert buf.capacity == rows * B and buf.rows == rows and int(vb.size(buf)) == 0
    np.testing.assert_array_equal(buf.episode_id, -1)
    for s in range(15):
        buf = vb.add(buf, {k: v[s] for k, v in stream.items()}, done[s] > 0)  # bool done
        assert int(buf.rows_filled) == min(s + 1, rows)
        assert int(vb.size(buf)) == min(s + 1, rows) * B
        assert int(buf.head) == (s + 1) % rows
    np.testing.assert_array_equal(buf.current_episode, [5, 15])
    np.testing.assert_array_equal(buf.episode_id, buf.data["episode"])
    assert buf.head.dtype == jnp.int32 and buf.rows_filled.dtype == jnp.int32
    assert not buf.head.weak_type


def _small():
    stream, done = make_stream(20, [[3], [4]])
    buf = vb.init({k: v[0, 0] for k, v in stream.items()}, 2, 20, 5)
    return fill(buf, stream, done), {k: v[0] for k, v in stream.items()}, done[0]


def _sf(**kw):
    buf, _, _ = _small()
    base = dict(batch_size=8, gamma=0.9, max_offset=3)
    base.update(kw)
    return vb.sample_future(buf, jax.random.PRNGKey(0), **base)


def _add(tr_update, done=None):
    buf, tr, d = _small()
    return vb.add(buf, {**tr, **tr_update}, d if done is None else done)


EX = {"x": np.zeros(3, np.float32)}
ERRORS = {
    "capacity_small": (lambda: vb.init(EX, 4, 39, 5), "capacity"),
    "capacity_zero": (lambda: vb.init(EX, 4, 0, 5), "capacity=0"),
    "num_envs": (lambda: vb.init(EX, 0, 100, 5), "num_envs=0"),
    "max_episode_length": (lambda: vb.init(EX, 2, 100, -1), "max_episode_length=-1"),
    "example": (lambda: vb.init({}, 2, 100, 5), "example_transition"),
    "field_shape": (lambda: _add({"vec": np.zeros((2, 3), np.float32)}), "'vec'"),
    "field_dtype": (lambda: _add({"t": np.zeros((2,), np.float32)}), "'t'"),
    "field_missing": (lambda: _add({"extra": np.zeros((2,), np.int32)}), "extra"),
    "done_shape": (lambda: _add({}, done=np.zeros(3)), "done"),
    "window_large": (lambda: _sf(window=21), "window=21"),
    "window_small": (lambda: _sf(window=1), "window=1"),
    "distribution": (lambda: _sf(offset_distribution="exponential"), "geometric"),
    "gamma_one": (lambda: _sf(gamma=1.0), "gamma=1.0"),
    "gamma_zero": (lambda: _sf(gamma=0.0), "gamma=0.0"),
    "max_offset": (lambda: _sf(max_offset=0), "max_offset=0"),
    "batch_size": (lambda: _sf(batch_size=0), "batch_size=0"),
    "transitions_window": (lambda: vb.sample_transitions(
        _small()[0], jax.random.PRNGKey(0), 4, window=100), "window=100"),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_errors_name_the_argument(case):
    fn, match = ERRORS[case]
    with pytest.raises(ValueError, match=match.replace("[", r"\[")) as e:
        fn()
    if case == "distribution":
        assert "uniform" in str(e.value)
