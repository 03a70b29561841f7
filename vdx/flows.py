"""Conditional RealNVP (affine coupling flow) as pure functions over pytrees.

This is the density estimator of the UVD paper (Sec. 2.4, App. A), a
"simplified RealNVP" that models ``p(x | c)`` for a data vector ``x`` in R^D
and a context ``c`` in R^C.

Math
----
Normalising direction.  The flow is written in the *normalising* direction
``z = f(x; c)`` (data -> base noise), ``z ~ N(0, I_D)``.  ``f`` is a chain of
``K`` affine coupling layers ``f = f_{K-1} o ... o f_0``.  Layer ``k`` has a
binary mask ``m_k`` (1 = dimension kept, it conditions the layer; 0 =
dimension transformed) and a conditioner MLP ``g_k``:

    (s_raw, t) = g_k([m_k * x, c])               # leaky ReLU (slope 0.01) MLP
    s          = (1 - m_k) * tanh(s_raw)         # bounded log-scale
    t          = (1 - m_k) * t                   # linear shift
    x'         = (x + t) * exp(s)                # kept dims: identity

(the authors' coupling, ``generative/rnvp.py``).  Each layer's Jacobian is
triangular with diagonal ``exp(s)``, so ``log|det df_k/dx| = sum_d s_d``.

Change of variables.  With ``z = f(x; c)``

    log p(x | c) = log N(z; 0, I) + log|det df/dx|
                 = sum_d [ log N(z_d; 0, 1) + sum_k s_{k,d} ]

``log_prob_terms`` returns the bracket per dimension ``d`` (in x's own
dimension order), so its sum over the last axis is exactly ``log p(x | c)``.

Averaged logits (App. D).  For value densities the paper divides the logits by
the dimension: ``log_prob(..., reduce="mean") = log p(x | c) / D``.  This only
rescales ``log F`` by a constant, so maximum likelihood is unaffected, but it
keeps density-based Q values (``p^(1/D)``) numerically tame.

Sampling runs the inverse (generative) direction ``x = f^{-1}(z; c)``, layers
in reverse order, each ``x = x' * exp(-s) - t`` (``s, t`` depend only on the
kept dims, which the layer leaves unchanged).

Masks.  Layer ``2j`` transforms the first half ``[0, D//2)`` and keeps the
rest, layer ``2j+1`` the other way round.  With ``random_order=True`` every
pair of layers ``(2j, 2j+1)`` draws a fixed random permutation of the
dimensions from ``mask_seed`` (the authors' "random ordering").  Only the
masks are permuted, x itself is never reordered, so the per-dimension terms
stay in x's order.

Parameters.  ``FlowParams.layers`` is the trainable pytree (float32 arrays
only): per layer a list of ``{"w": (in, out), "b": (out,)}`` dicts; it is the
only pytree leaf of ``FlowParams``.  ``FlowParams.masks`` is static structure
(a tuple of 0/1 tuples, part of the treedef, never traced, never trained), so
the whole ``FlowParams`` can be handed to an optimiser or ``vmap``-ed over a
seed axis; seeds stacked together share their masks (they come from
``mask_seed``, a Python int, not from the traced init key).

The last conditioner layer is initialised to zero, so a fresh flow is the
identity and its ``log_prob`` is the standard normal log density.

Why not distrax.  ``distrax.MaskedCoupling`` (and ``Chain``/``Transformed``)
sum the log-determinant over the event dimensions, so the per-dimension terms
``log_prob_terms`` needs (for App. D averaging and for callers that choose
their own reduction) are lost; the coupling is therefore written here.
"""

from __future__ import annotations

import math
from typing import Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np

from vdx.precision import matmul

__all__ = [
    "FlowParams",
    "init",
    "make_masks",
    "normalize",
    "normalize_and_log_det",
    "denormalize",
    "log_prob_terms",
    "log_prob",
    "sample",
]

_LEAKY_SLOPE = 0.01  # torch.nn.LeakyReLU default
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@flax.struct.dataclass
class FlowParams:
    """Flow parameters. ``layers`` is trainable, ``masks`` is fixed (see module doc)."""

    layers: list  # per coupling layer: list of {"w", "b"} dense layers (float32)
    # (num_layers, D) of 0/1; 1 = kept (conditions), 0 = transformed. Static (see module doc).
    masks: tuple = flax.struct.field(pytree_node=False)

    @property
    def mask_array(self) -> np.ndarray:
        """The masks as a (num_layers, D) float32 numpy array."""
        return np.asarray(self.masks, np.float32)


# --------------------------------------------------------------------------- init


def make_masks(x_dim: int, num_layers: int, random_order: bool, mask_seed: int = 0) -> tuple:
    """(num_layers, D) 0/1 masks as a hashable tuple of tuples (static structure)."""
    # Even layers keep [D//2, D) and transform [0, D//2); odd layers the reverse.
    base = (np.arange(x_dim) >= x_dim // 2).astype(np.int64)
    pair = np.stack([base, 1 - base])  # (2, D)
    num_pairs = (num_layers + 1) // 2
    masks = np.tile(pair, (num_pairs, 1))  # (2 * num_pairs, D)
    if random_order:
        # one fixed permutation per pair of layers
        rng = np.random.default_rng(mask_seed)
        perms = np.stack([rng.permutation(x_dim) for _ in range(num_pairs)])
        masks = np.take_along_axis(masks, np.repeat(perms, 2, axis=0), axis=-1)
    return tuple(tuple(int(v) for v in row) for row in masks[:num_layers])


def init(
    key,
    x_dim: int,
    context_dim: int,
    num_layers: int = 6,
    hidden_sizes: Sequence[int] = (300, 300),
    random_order: bool = False,
    mask_seed: int = 0,
) -> FlowParams:
    """Initialise a conditional RealNVP that is the identity map.

    Each conditioner maps ``[masked x, context]`` (``x_dim + context_dim``) through
    ``hidden_sizes`` to ``2 * x_dim`` outputs (log-scale, shift); its last layer
    is zero.  ``random_order`` permutes which dimensions form the two halves, by a
    permutation drawn from the Python int ``mask_seed`` (static, shared by vmapped seeds).
    """
    x_dim, context_dim, num_layers = int(x_dim), int(context_dim), int(num_layers)
    if x_dim < 2:
        raise ValueError(f"x_dim must be >= 2 for a coupling flow, got x_dim={x_dim}")
    if context_dim < 0:
        raise ValueError(f"context_dim must be >= 0, got context_dim={context_dim}")
    if num_layers < 1:
        raise ValueError(f"num_layers must be >= 1, got num_layers={num_layers}")
    hidden_sizes = tuple(int(h) for h in hidden_sizes)
    masks = make_masks(x_dim, num_layers, bool(random_order), int(mask_seed))
    return _init_impl(key, x_dim, context_dim, num_layers, hidden_sizes, masks)


def _init_impl(key, x_dim, context_dim, num_layers, hidden_sizes, masks) -> FlowParams:
    _, key_layers = jax.random.split(key)  # (the first half once drew the masks; kept so
    # a flow's weights do not change with this refactor)
    sizes = [x_dim + context_dim, *hidden_sizes]
    # torch.nn.Linear default init U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for w and b of the hidden
    # layers; one uniform draw for everything (one RNG call keeps jit/vmap compile times small).
    shapes = [((a, b), (b,)) for a, b in zip(sizes[:-1], sizes[1:])]
    per_layer = sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))
    flat = jax.random.uniform(key_layers, (num_layers, per_layer), jnp.float32, -1.0, 1.0)
    layers = []
    for k in range(num_layers):
        mlp, offset = [], 0
        for (w_shape, b_shape) in shapes:
            bound = 1.0 / math.sqrt(w_shape[0])
            n_w, n_b = w_shape[0] * w_shape[1], b_shape[0]
            w = flat[k, offset : offset + n_w].reshape(w_shape) * bound
            b = flat[k, offset + n_w : offset + n_w + n_b] * bound
            mlp.append({"w": w, "b": b})
            offset += n_w + n_b
        # zero last layer: s = t = 0, so a fresh flow is the identity
        mlp.append({"w": jnp.zeros((sizes[-1], 2 * x_dim), jnp.float32), "b": jnp.zeros((2 * x_dim,), jnp.float32)})
        layers.append(mlp)
    return FlowParams(layers=layers, masks=masks)


# --------------------------------------------------------------------------- core


def _conditioner(mlp: list, h: jax.Array, precision: str):
    for layer in mlp[:-1]:
        h = jax.nn.leaky_relu(matmul(h, layer["w"], precision) + layer["b"], _LEAKY_SLOPE)
    out = matmul(h, mlp[-1]["w"], precision) + mlp[-1]["b"]
    s_raw, t = jnp.split(out, 2, axis=-1)
    return jnp.tanh(s_raw), t


def _layer_st(mlp, mask, x, context, precision):
    """Masked log-scale and shift of one coupling layer (zero on kept dims)."""
    s, t = _conditioner(mlp, jnp.concatenate([x * mask, context], axis=-1), precision)
    free = 1.0 - mask
    return s * free, t * free


def _prepare(params: FlowParams, x, context):
    x = jnp.asarray(x)
    d = len(params.masks[0])
    if x.shape[-1:] != (d,):
        raise ValueError(f"x must have trailing dimension {d}, got shape {x.shape}")
    c_dim = params.layers[0][0]["w"].shape[-2] - d
    if context is None:
        context = jnp.zeros(x.shape[:-1] + (0,), x.dtype)
    context = jnp.asarray(context)
    if context.shape[-1:] != (c_dim,):
        raise ValueError(f"context must have trailing dimension {c_dim}, got shape {context.shape}")
    dtype = jnp.result_type(x, context, *jax.tree_util.tree_leaves(params.layers))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    batch = jnp.broadcast_shapes(x.shape[:-1], context.shape[:-1])
    x = jnp.broadcast_to(x.astype(dtype), batch + (d,))
    context = jnp.broadcast_to(context.astype(dtype), batch + (c_dim,))
    masks = jnp.asarray(params.mask_array, dtype)
    return x, context, masks


def normalize_and_log_det(params: FlowParams, x, context, precision: str = "global"):
    """Normalising map ``z = f(x; c)`` and per-dimension ``sum_k s_{k,d}`` (both ``(..., D)``).

    ``log_det.sum(-1) = log|det df/dx|``.
    """
    x, context, masks = _prepare(params, x, context)
    log_det = jnp.zeros_like(x)
    for k, mlp in enumerate(params.layers):
        s, t = _layer_st(mlp, masks[k], x, context, precision)
        x = (x + t) * jnp.exp(s)
        log_det = log_det + s
    return x, log_det


def normalize(params: FlowParams, x, context, precision: str = "global") -> jax.Array:
    """Normalising map data -> base noise, ``z = f(x; c)``, shape ``(..., D)``."""
    return normalize_and_log_det(params, x, context, precision)[0]


def denormalize(params: FlowParams, z, context, precision: str = "global") -> jax.Array:
    """Generative map base noise -> data, ``x = f^{-1}(z; c)``, shape ``(..., D)``."""
    x, context, masks = _prepare(params, z, context)
    for k in reversed(range(len(params.layers))):
        s, t = _layer_st(params.layers[k], masks[k], x, context, precision)
        x = x * jnp.exp(-s) - t
    return x


def log_prob_terms(params: FlowParams, x, context, precision: str = "global") -> jax.Array:
    """Per-dimension log-density terms ``(..., D)``; their sum is ``log p(x | c)``.

    Term ``d`` is ``log N(z_d; 0, 1) + sum_k s_{k,d}`` with ``z = f(x; c)``, in x's order.
    """
    z, log_det = normalize_and_log_det(params, x, context, precision)
    return -0.5 * jnp.square(z) - _HALF_LOG_2PI + log_det


def log_prob(params: FlowParams, x, context, reduce: str = "sum",
             precision: str = "global") -> jax.Array:
    """``log p(x | c)`` (``reduce="sum"``) or averaged logits ``log p(x | c) / D`` (``"mean"``, App. D);
    the conditioners multiply at `precision` (`vdx.precision.PRECISIONS`)."""
    if reduce not in ("sum", "mean"):
        raise ValueError(f'reduce must be "sum" or "mean", got {reduce!r}')
    terms = log_prob_terms(params, x, context, precision)
    return terms.sum(-1) if reduce == "sum" else terms.mean(-1)


def sample(params: FlowParams, key, context, n: int, precision: str = "global") -> jax.Array:
    """Draw ``n`` samples per context: ``(n, *context.shape[:-1], D)``.

    The base noise is ``jax.random.normal(key, (n, *context.shape[:-1], D), dtype)``
    (dtype of the params/context), mapped through ``denormalize``.  ``context`` may be
    ``None`` for a flow with ``context_dim == 0`` (then the result is ``(n, D)``).
    """
    d = len(params.masks[0])
    if context is None:
        c_dim = params.layers[0][0]["w"].shape[-2] - d
        context = jnp.zeros((c_dim,), params.layers[0][0]["w"].dtype)
    context = jnp.asarray(context)
    dtype = jnp.result_type(context, *jax.tree_util.tree_leaves(params.layers))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    batch = context.shape[:-1]
    z = jax.random.normal(key, (int(n), *batch, d), dtype)
    return denormalize(params, z, context, precision)
