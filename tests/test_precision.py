"""Per-network matmul precision (vdx/precision.py): the bf16 matmul and its custom VJP, the
parameter trees every precision shares, the config check, and learning unchanged with the actor
and critics in bf16 (the flow in float32)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from test_learning import train_and_evaluate
from vdx import config as config_lib
from vdx import flows, networks, precision, presets, train


def _data():
    kx, kw, kg = jax.random.split(jax.random.key(0), 3)
    return (jax.random.normal(kx, (3, 5, 40)), jax.random.normal(kw, (40, 24)) / 6,
            jax.random.normal(kg, (3, 5, 24)))


def test_bf16_matmul_rounds_the_inputs_only_and_returns_float32():
    x, w, _ = _data()
    y = precision.matmul(x, w, "bf16")
    assert y.dtype == jnp.float32
    want = jnp.einsum("...k,kn->...n", x.astype(jnp.bfloat16).astype(jnp.float32),
                      w.astype(jnp.bfloat16).astype(jnp.float32), precision="highest")
    np.testing.assert_allclose(y, want, rtol=1e-5, atol=1e-5)  # exact products, f32 sums
    exact = jnp.einsum("...k,kn->...n", x, w, precision="highest")
    err = float(jnp.max(jnp.abs(y - exact)) / jnp.max(jnp.abs(exact)))
    assert 1e-4 < err < 2e-2  # bfloat16's 8-bit mantissa, not float32


def test_bf16_gradients_are_the_bf16_matmuls_of_the_rounded_cotangent():
    x, w, g = _data()
    _, vjp = jax.vjp(lambda x, w: precision.matmul(x, w, "bf16"), x, w)
    dx, dw = vjp(g)
    assert dx.dtype == dw.dtype == jnp.float32 and dx.shape == x.shape and dw.shape == w.shape
    r = lambda a: a.astype(jnp.bfloat16).astype(jnp.float32)  # noqa: E731
    np.testing.assert_allclose(dx, jnp.einsum("...n,kn->...k", r(g), r(w), precision="highest"),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dw, jnp.einsum("...k,...n->kn", r(x), r(g), precision="highest"),
                               rtol=1e-5, atol=1e-4)
    exact_dx = jnp.einsum("...n,kn->...k", g, w, precision="highest")
    assert float(jnp.max(jnp.abs(dx - exact_dx)) / jnp.max(jnp.abs(exact_dx))) < 2e-2


@pytest.mark.parametrize("name", ["global", "float32", "tf32"])
def test_float32_precisions_are_exact_on_cpu(name):
    x, w, _ = _data()
    np.testing.assert_allclose(precision.matmul(x, w, name),
                               jnp.einsum("...k,kn->...n", x, w, precision="highest"),
                               rtol=1e-6, atol=1e-6)


def test_every_precision_has_the_same_parameter_tree():
    """Checkpoints and parameters do not depend on the precision (only the matmuls do)."""
    state, action = jnp.zeros((7, 10)), jnp.zeros((7, 3))
    trees = []
    for name in precision.PRECISIONS:
        critic = networks.TwinCritic((16, 16), precision=name)
        params = critic.init(jax.random.key(1), state, action)
        q = critic.apply(params, state + 0.5, action)
        assert q.shape == (2, 7) and q.dtype == jnp.float32
        trees.append(params)
    for tree in trees[1:]:
        assert jax.tree.structure(tree) == jax.tree.structure(trees[0])
        for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(trees[0])):
            np.testing.assert_array_equal(a, b)  # same init: the precision is not a parameter


def test_flow_log_prob_in_bf16_is_close_to_float32():
    params = flows.init(jax.random.key(2), 3, 6, num_layers=4, hidden_sizes=(32, 32))
    # non-zero last layers, so the conditioners matter
    params = params.replace(layers=jax.tree.map(
        lambda p: p + 0.05 * jax.random.normal(jax.random.key(3), p.shape), params.layers))
    x, c = jax.random.normal(jax.random.key(4), (64, 3)), jax.random.normal(jax.random.key(5), (64, 6))
    exact = flows.log_prob(params, x, c, precision="float32")
    np.testing.assert_array_equal(flows.log_prob(params, x, c), exact)  # global = f32 on cpu
    approx = flows.log_prob(params, x, c, precision="bf16")
    assert 0 < float(jnp.max(jnp.abs(approx - exact))) < 0.05


@pytest.mark.parametrize("field", ["actor_precision", "critic_precision", "flow_precision"])
def test_an_unknown_precision_is_a_one_line_config_error(field):
    c = presets.pointmass("uvd")
    c[field] = "fp8"
    with pytest.raises(config_lib.ConfigError, match=rf"config\.{field}='fp8' is invalid: "
                                                     r"accepted: .*global.*bf16"):
        train.validate(c)


@pytest.mark.slow
@pytest.mark.parametrize("learner", ["her", "uvd"])
def test_point_mass_learns_with_the_actor_and_critics_in_bf16(learner):
    """The learning result holds with bf16 actor and critic matmuls (the flow in float32): the
    same task and steps as tests/test_learning.py's float32 run, the same bar."""
    c = presets.pointmass(learner)
    c.actor_precision = c.critic_precision = "bf16"
    c.flow_precision = "float32"
    history = train_and_evaluate(c, 6_000)
    final = float(history[-1]["eval_success_any"][0])
    assert final >= 0.9, [float(h["eval_success_any"][0]) for h in history]


def test_bf16_matmul_under_vmap_over_seeds():
    """A seed sweep vmaps every network: the bf16 matmul and its gradients batch (XLA:CPU has no
    batched bf16 x bf16 -> f32 dot; vdx/precision.py multiplies the rounded values as f32)."""
    x, w, g = _data()
    xs, ws = jnp.stack([x, 2 * x]), jnp.stack([w, -w])
    ys = jax.jit(jax.vmap(lambda x, w: precision.matmul(x, w, "bf16")))(xs, ws)
    np.testing.assert_array_equal(ys[0], precision.matmul(x, w, "bf16"))
    grads = jax.jit(jax.vmap(jax.grad(lambda w, x: jnp.sum(precision.matmul(x, w, "bf16") * g))))(
        ws, xs)
    assert grads.shape == ws.shape and bool(jnp.all(jnp.isfinite(grads)))


def test_the_run_header_names_the_networks_off_the_global_precision():
    c = presets.pointmass("uvd")
    assert precision.header(c) == ""
    c.actor_precision, c.critic_precision = "bf16", "tf32"
    assert precision.header(c) == " (actor bf16, critic tf32: float32 on cpu)"
