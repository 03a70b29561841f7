"""Matmul precision per network: the actor and critics may run on tensor cores while the flow's
log-density (and so exp(log F) in UVD's target, eqs. 3-4) stays float32.

`config.actor_precision`, `config.critic_precision` and `config.flow_precision` each take one of
`PRECISIONS`; every dense layer of that network multiplies with `dot_general(name)`:

- "global": whatever `config.matmul_precision` (JAX's default matmul precision) says;
- "float32": full float32 (`lax.Precision.HIGHEST`), whatever the global setting;
- "tf32": TensorFloat-32 inputs (10-bit mantissa), float32 accumulation and output
  (`lax.DotAlgorithmPreset.TF32_TF32_F32`) on GPU; a CPU has no TF32 mode, and there the layer
  multiplies in float32 (the run's header says so);
- "bf16": bfloat16 inputs (8-bit mantissa), float32 accumulation and output, in the forward and
  both backward matmuls (a custom VJP: the cotangent is rounded to bfloat16 for the two gradient
  matmuls, the gradients come back float32). Parameters, optimiser states, activations and the
  bias add stay float32: only the matmul inputs are rounded.

The global setting still governs everything else (the MJX physics, the flow where "global").
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

PRECISIONS = ("global", "float32", "tf32", "bf16")


def check(field: str, name: str) -> None:
    """ValueError naming `field` unless `name` is one of `PRECISIONS`."""
    if name not in PRECISIONS:
        raise ValueError(f"config.{field}={name!r} is invalid: accepted: {', '.join(PRECISIONS)}")


def header(config) -> str:
    """The networks whose precision is not "global", for the run's header line, e.g.
    " (actor bf16, critic tf32: float32 on cpu)"; "" when every network follows the global one."""
    parts = []
    for network in ("actor", "critic", "flow"):
        name = config[f"{network}_precision"]
        if name != "global":
            cpu = name == "tf32" and jax.default_backend() == "cpu"
            parts.append(f"{network} {name}{': float32 on cpu' if cpu else ''}")
    return f" ({', '.join(parts)})" if parts else ""


def _bf16_dot(a: jax.Array, b: jax.Array, dimension_numbers) -> jax.Array:
    """dot_general of bfloat16 operands with float32 accumulation and output. XLA:CPU has no
    such dot for batched (vmapped) operands, so there the bfloat16 values are multiplied as
    float32: the same products (a product of two bfloat16 numbers is exact in float32)."""
    if jax.default_backend() == "cpu":
        return jax.lax.dot_general(a.astype(jnp.float32), b.astype(jnp.float32),
                                   dimension_numbers, precision=jax.lax.Precision.HIGHEST)
    return jax.lax.dot_general(a, b, dimension_numbers, preferred_element_type=jnp.float32)


@jax.custom_vjp
def _bf16_matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    """x @ w over x's last axis with bfloat16 inputs and float32 accumulation / output."""
    return _bf16_matmul_fwd(x, w)[0]


def _bf16_matmul_fwd(x, w):
    x16, w16 = x.astype(jnp.bfloat16), w.astype(jnp.bfloat16)
    return _bf16_dot(x16, w16, (((x.ndim - 1,), (0,)), ((), ()))), (x16, w16)


def _bf16_matmul_bwd(residuals, g):
    x16, w16 = residuals
    g16 = g.astype(jnp.bfloat16)
    # dx = g @ w^T;  dw = sum over the batch axes of x^T g
    dx = _bf16_dot(g16, w16, (((g.ndim - 1,), (1,)), ((), ())))
    batch_axes = tuple(range(x16.ndim - 1))
    dw = _bf16_dot(x16, g16, ((batch_axes, batch_axes), ((), ())))
    return dx, dw


_bf16_matmul.defvjp(_bf16_matmul_fwd, _bf16_matmul_bwd)


def matmul(x: jax.Array, w: jax.Array, name: str) -> jax.Array:
    """x @ w (x's last axis against w's first) at precision `name` (one of `PRECISIONS`)."""
    if name == "bf16":
        return _bf16_matmul(x, w)
    dims = (((x.ndim - 1,), (0,)), ((), ()))
    return jax.lax.dot_general(x, w, dims, precision=_lax_precision(name))


def _lax_precision(name: str):
    if name == "global":
        return None
    if name == "float32":
        return jax.lax.Precision.HIGHEST
    if name == "tf32":
        if jax.default_backend() == "cpu":  # no TF32 on a CPU: exact float32 (see module doc)
            return jax.lax.Precision.HIGHEST
        return jax.lax.DotAlgorithmPreset.TF32_TF32_F32
    check("precision", name)
    raise AssertionError(name)


def dot_general(name: str) -> Callable:
    """A `lax.dot_general` stand-in for `flax.linen.Dense(dot_general=...)` at precision
    `name`; Dense's own `precision` argument (None) is ignored."""
    check("precision", name)

    def dense_dot_general(x, w, dimension_numbers, precision=None, preferred_element_type=None):
        (lhs, rhs), batch = dimension_numbers
        if tuple(lhs) != (x.ndim - 1,) or tuple(rhs) != (0,) or batch != ((), ()):
            raise ValueError(f"unexpected dense dimension numbers {dimension_numbers}")
        return matmul(x, w, name)

    return dense_dot_general
