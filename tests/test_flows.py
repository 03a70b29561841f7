"""Tests for vdx.flows (conditional RealNVP). CPU, small and fast."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree

from vdx import flows

D, C = 5, 3  # odd D: halves of size 2 and 3
SMALL = dict(num_layers=4, hidden_sizes=(16, 16))


# Everything is jitted: on a loaded 2-core CPU, eager op-by-op dispatch compiles each primitive
# separately and dominates the runtime. XLA's LLVM optimisation level 0 compiles ~3x faster and
# these tiny graphs don't need optimised code (per-jit option, nothing global is changed).
_jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})
log_prob = _jit(flows.log_prob, static_argnames="reduce")
log_prob_terms = _jit(flows.log_prob_terms)
normalize = _jit(flows.normalize)
denormalize = _jit(flows.denormalize)
sample = _jit(flows.sample, static_argnums=3)


def _perturb_impl(params, key, scale=0.3):
    """Add N(0, scale^2) noise to every trainable leaf (so the flow is far from identity)."""
    flat, unravel = ravel_pytree(params.layers)
    flat = flat + scale * jax.random.normal(key, flat.shape, flat.dtype)
    return params.replace(layers=unravel(flat))


_perturb = _jit(_perturb_impl)


def _random_flow(seed, random_order, x_dim=D, context_dim=C, **kw):
    kw = {**SMALL, **kw}
    params = flows.init(jax.random.PRNGKey(seed), x_dim, context_dim, random_order=random_order, **kw)
    return _perturb(params, jax.random.PRNGKey(seed + 1000))


def _std_normal_logpdf(z):
    return -0.5 * jnp.square(z) - 0.5 * jnp.log(2.0 * jnp.pi)


@_jit
@functools.partial(jax.vmap, in_axes=(None, 0, 0))
def _reference_log_prob(params, x, c):
    """log N(f(x)) + log|det df/dx| for ONE sample, Jacobian by jax.jacfwd."""
    fwd = lambda x_: flows.normalize(params, x_, c)  # noqa: E731
    z = fwd(x)
    jac = jax.jacfwd(fwd)(x)
    sign, logabsdet = jnp.linalg.slogdet(jac)
    return _std_normal_logpdf(z).sum() + logabsdet, sign


def _data(seed, n=16, x_dim=D, context_dim=C, dtype=jnp.float32):
    kx, kc = jax.random.split(jax.random.PRNGKey(seed))
    x = jax.random.normal(kx, (n, x_dim), dtype)
    c = jax.random.normal(kc, (n, context_dim), dtype)
    return x, c


# ------------------------------------------------------------------ change of variables


@pytest.mark.parametrize("random_order", [False, True])
def test_log_prob_matches_jacobian_float32(random_order):
    params = _random_flow(0, random_order)
    x, c = _data(1)
    got = log_prob(params, x, c)
    ref, sign = _reference_log_prob(params, x, c)
    assert got.dtype == jnp.float32 and got.shape == (x.shape[0],)
    assert np.all(np.asarray(sign) > 0)  # each coupling has a positive triangular Jacobian
    # the flow is really non-trivial: far from the identity log density
    assert np.max(np.abs(np.asarray(got - _std_normal_logpdf(x).sum(-1)))) > 1.0
    # float32: 1e-4 absolute plus 1e-6 relative (a perturbed flow reaches |log p| ~ 1e2..1e3)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(log_prob_terms(params, x, c).sum(-1), got, rtol=0, atol=1e-5)


@pytest.mark.parametrize("random_order", [False, True])
def test_log_prob_matches_jacobian_float64(random_order):
    params32 = _random_flow(2, random_order)
    with jax.enable_x64(True):
        params = params32.replace(layers=jax.tree_util.tree_map(lambda w: w.astype(jnp.float64), params32.layers))
        x, c = _data(3, dtype=jnp.float64)
        got = log_prob(params, x, c)
        ref, _ = _reference_log_prob(params, x, c)
        assert got.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=0, atol=1e-8)
    # x64 must not leak out of the context into other tests
    assert jnp.zeros(()).dtype == jnp.float32
    assert not jax.config.jax_enable_x64


@pytest.mark.parametrize("random_order", [False, True])
def test_terms_in_x_order_single_layer(random_order):
    """With one layer the kept dims have term exactly log N(x_d): checks the dim order of the terms."""
    params = _random_flow(4, random_order, num_layers=1)
    x, c = _data(5)
    terms = log_prob_terms(params, x, c)
    kept = np.asarray(params.masks[0]) == 1.0
    assert kept.sum() == D - D // 2
    np.testing.assert_allclose(terms[:, kept], _std_normal_logpdf(x)[:, kept], rtol=0, atol=1e-6)
    assert np.max(np.abs(np.asarray(terms[:, ~kept] - _std_normal_logpdf(x)[:, ~kept]))) > 0.1


@pytest.mark.parametrize("random_order", [False, True])
def test_masks(random_order):
    params = flows.init(jax.random.PRNGKey(0), 7, C, num_layers=6, hidden_sizes=(8,), random_order=random_order)
    m = params.mask_array
    assert isinstance(params.masks, tuple) and hash(params.masks)  # static structure, not a leaf
    assert m.shape == (6, 7) and m.dtype == np.float32
    assert set(np.unique(m)) <= {0.0, 1.0}
    np.testing.assert_array_equal(m[0::2] + m[1::2], 1.0)  # pairs alternate halves
    np.testing.assert_array_equal((1 - m).sum(-1), [3, 4, 3, 4, 3, 4])  # D//2 then D - D//2 transformed
    if random_order:
        assert not np.array_equal(m[0], m[2]) or not np.array_equal(m[2], m[4])
    else:
        np.testing.assert_array_equal(m[0], [0, 0, 0, 1, 1, 1, 1])
        np.testing.assert_array_equal(m[0], m[2])


# ------------------------------------------------------------------ identity, inverse, mean


@pytest.mark.parametrize("random_order", [False, True])
def test_fresh_flow_is_identity(random_order):
    params = flows.init(jax.random.PRNGKey(7), D, C, random_order=random_order, **SMALL)
    x, c = _data(8)
    np.testing.assert_allclose(normalize(params, x, c), x, rtol=0, atol=0)
    np.testing.assert_allclose(log_prob(params, x, c), _std_normal_logpdf(x).sum(-1), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("random_order", [False, True])
def test_sample_and_normalize_are_inverses(random_order):
    params = _random_flow(9, random_order)
    key = jax.random.PRNGKey(10)
    ctx = jax.random.normal(jax.random.PRNGKey(11), (3, C))
    xs = sample(params, key, ctx, 7)
    assert xs.shape == (7, 3, D)
    noise = jax.random.normal(key, (7, 3, D))
    assert np.max(np.abs(np.asarray(xs - noise))) > 0.1  # sampling is not the identity
    np.testing.assert_allclose(normalize(params, xs, ctx), noise, rtol=0, atol=1e-5)
    x, c = _data(12)
    np.testing.assert_allclose(denormalize(params, normalize(params, x, c), c), x, rtol=0, atol=1e-5)
    np.testing.assert_allclose(normalize(params, denormalize(params, x, c), c), x, rtol=0, atol=1e-5)


def test_mean_is_sum_over_dim():
    params = _random_flow(13, True)
    x, c = _data(14)
    s = log_prob(params, x, c)
    np.testing.assert_allclose(log_prob(params, x, c, reduce="mean"), s / D, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(log_prob(params, x, c, reduce="sum"), s, rtol=0, atol=0)


# ------------------------------------------------------------------ shapes, errors, transforms


def test_batch_axes_broadcast():
    params = _random_flow(15, False)
    x = jax.random.normal(jax.random.PRNGKey(0), (4, 1, D))
    c = jax.random.normal(jax.random.PRNGKey(1), (1, 3, C))
    lp = log_prob(params, x, c)
    assert lp.shape == (4, 3)
    assert log_prob_terms(params, x, c).shape == (4, 3, D)
    full = log_prob(params, jnp.broadcast_to(x, (4, 3, D)), jnp.broadcast_to(c, (4, 3, C)))
    np.testing.assert_allclose(lp, full, rtol=0, atol=1e-6)
    assert log_prob(params, x[:, 0], c[0, 0]).shape == (4,)  # one context for all x
    assert log_prob(params, x[0, 0], c[0, 0]).shape == ()
    assert sample(params, jax.random.PRNGKey(2), jnp.zeros((2, 3, C)), 5).shape == (5, 2, 3, D)
    assert sample(params, jax.random.PRNGKey(2), jnp.zeros((C,)), 5).shape == (5, D)


def test_bad_arguments_raise():
    params = _random_flow(16, False)
    x, c = _data(17)
    with pytest.raises(ValueError, match=r'"sum".*"mean"'):
        log_prob(params, x, c, reduce="bogus")
    with pytest.raises(ValueError, match="x_dim"):
        flows.init(jax.random.PRNGKey(0), 1, C)
    with pytest.raises(ValueError):
        log_prob(params, x[:, :-1], c)


def test_jit_vmap_grad_over_seed_axis():
    keys = jax.random.split(jax.random.PRNGKey(18), 3)
    init = lambda k: flows.init(k, D, C, random_order=True, **SMALL)  # noqa: E731
    seeds = _jit(jax.vmap(init))(keys)
    eager = jax.vmap(init)(keys)  # the other init path (no enclosing jit) gives the same params
    for a, b in zip(jax.tree_util.tree_leaves(seeds), jax.tree_util.tree_leaves(eager)):
        np.testing.assert_array_equal(a, b)
    assert seeds.mask_array.shape == (4, D)  # static: one set of masks shared by the seeds
    assert len(jax.tree_util.tree_leaves(seeds)) == len(jax.tree_util.tree_leaves(seeds.layers))
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(seeds.layers))
    seeds = _jit(jax.vmap(_perturb_impl))(seeds, keys)
    x, c = _data(19)
    lp = _jit(jax.vmap(flows.log_prob, in_axes=(0, None, None)))(seeds, x, c)
    assert lp.shape == (3, x.shape[0])
    take = _jit(lambda tree, i: jax.tree_util.tree_map(lambda a: a[i], tree))
    for i in range(3):  # the vmapped result equals per-seed evaluation
        np.testing.assert_allclose(lp[i], log_prob(take(seeds, i), x, c), rtol=1e-6, atol=1e-5)

    def loss(params):
        return -flows.log_prob(params, x, c).mean()

    # (the fit test below differentiates w.r.t. layers only, the documented pattern)
    g = _jit(jax.grad(loss))(take(seeds, 0))
    leaves = jax.tree_util.tree_leaves(g.layers)
    assert all(np.all(np.isfinite(leaf)) for leaf in leaves)
    assert sum(float(jnp.abs(leaf).sum()) for leaf in leaves) > 0
    assert g.masks == seeds.masks  # masks are structure: no gradient leaf exists for them


# ------------------------------------------------------------------ distrax cross-check


def test_matches_distrax_masked_coupling_chain():
    distrax = pytest.importorskip("distrax", reason="distrax does not import cleanly")
    params = _random_flow(20, False)
    x, c = _data(21)

    def conditioner(mlp):
        def fn(masked_x):  # independent re-implementation of the conditioner MLP
            h = jnp.concatenate([masked_x, c], -1)
            for layer in mlp[:-1]:
                h = jnp.where(h @ layer["w"] + layer["b"] > 0, 1.0, 0.01) * (h @ layer["w"] + layer["b"])
            out = h @ mlp[-1]["w"] + mlp[-1]["b"]
            return jnp.tanh(out[..., :D]), out[..., D:]

        return fn

    # generative layer k (inverse of normalising layer k): x = exp(-s) * z - t
    gen = [
        distrax.MaskedCoupling(
            mask=params.mask_array[k] == 1.0,
            conditioner=conditioner(mlp),
            bijector=lambda st: distrax.ScalarAffine(shift=-st[1], log_scale=-st[0]),
        )
        for k, mlp in enumerate(params.layers)
    ]
    # Chain applies the last bijector first: x = g_0(g_1(...g_{K-1}(z)))
    dist = distrax.Transformed(distrax.MultivariateNormalDiag(jnp.zeros(D)), distrax.Chain(gen))
    np.testing.assert_allclose(_jit(dist.log_prob)(x), log_prob(params, x, c), rtol=0, atol=1e-4)


# ------------------------------------------------------------------ maximum likelihood fit


def _true_params(c):
    mean = jnp.stack([jnp.sin(2.0 * c), c**2], -1)
    s1 = 0.3 + 0.15 * c
    s2 = 0.25 * jnp.exp(0.5 * c)
    rho = 0.7 * c
    return mean, s1, s2, rho


def _sample_true(key, n):
    kc, ke = jax.random.split(key)
    c = jax.random.uniform(kc, (n,), minval=-1.0, maxval=1.0)
    e = jax.random.normal(ke, (n, 2))
    mean, s1, s2, rho = _true_params(c)
    x1 = mean[:, 0] + s1 * e[:, 0]
    x2 = mean[:, 1] + s2 * (rho * e[:, 0] + jnp.sqrt(1.0 - rho**2) * e[:, 1])
    return jnp.stack([x1, x2], -1), c[:, None]


def _true_conditional_entropy():
    """E_{c~U(-1,1)} H(x|c); H of a 2-D Gaussian is log(2 pi e) + log s1 + log s2 + 0.5 log(1 - rho^2)."""
    nodes, weights = np.polynomial.legendre.leggauss(64)  # exact to float64 for this smooth integrand
    c = nodes
    s1, s2, rho = 0.3 + 0.15 * c, 0.25 * np.exp(0.5 * c), 0.7 * c
    h = math.log(2 * math.pi * math.e) + np.log(s1) + np.log(s2) + 0.5 * np.log(1 - rho**2)
    return 0.5 * float(np.sum(weights * h))


def test_maximum_likelihood_fit_conditional_gaussian():
    steps, batch = 1500, 256
    params = flows.init(jax.random.PRNGKey(0), 2, 1, num_layers=4, hidden_sizes=(64, 64))
    schedule = optax.warmup_cosine_decay_schedule(0.0, 3e-3, 100, steps, end_value=3e-5)
    opt = optax.adam(schedule)

    def loss(layers, x, c):
        return -flows.log_prob(params.replace(layers=layers), x, c).mean()

    @jax.jit  # default optimisation: 1500 steps run ~2x faster than at level 0
    def train(layers, key):
        def step(carry, i):
            layers, opt_state = carry
            x, c = _sample_true(jax.random.fold_in(key, i), batch)  # fresh minibatch every step
            g = jax.grad(loss)(layers, x, c)
            updates, opt_state = opt.update(g, opt_state, layers)
            return (optax.apply_updates(layers, updates), opt_state), None

        (layers, _), _ = jax.lax.scan(step, (layers, opt.init(layers)), jnp.arange(steps))
        return layers

    layers = train(params.layers, jax.random.PRNGKey(1))
    x_te, c_te = _sample_true(jax.random.PRNGKey(2), 50_000)  # held out
    nll = float(jax.jit(loss)(layers, x_te, c_te))
    entropy = _true_conditional_entropy()
    gap = nll - entropy
    print(f"held-out NLL {nll:.4f}, true E_c H(x|c) {entropy:.4f}, gap {gap:+.4f} nats")
    assert abs(gap) < 0.05, (nll, entropy)
