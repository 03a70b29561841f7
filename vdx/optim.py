"""Optimisers and the one gradient step every vdx loss uses.

Adam or RMSprop (the authors' code used torch's RMSprop) with the learning rate a pytree leaf of
the optimiser state (`optax.inject_hyperparams`), so one compiled program serves a grid of
learning rates (`config.sweep`).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from vdx.config import CHOICES


def make_optimizer(name: str, learning_rate: float | jax.Array, weight_decay: float = 0.0
                   ) -> optax.GradientTransformation:
    """Adam or RMSprop whose learning rate lives in the optimiser state (a sweepable leaf).

    RMSprop follows torch's defaults (decay 0.99, eps 1e-8) as the authors used torch; weight
    decay is L2 added to the gradient (torch's `weight_decay`). "rmsprop" is optax's, whose
    default puts eps inside the square root, g / sqrt(nu + eps); "rmsprop_torch" is torch's
    `RMSprop`, g / (sqrt(nu) + eps) (optax's `eps_in_sqrt=False`), nu_0 = 0 in both. They
    differ where nu is not >> eps = 1e-8 (RMS gradients below ~1e-3): at nu = 1e-8 optax's
    step is 1/sqrt(2) of torch's, and as nu -> 0 it shrinks to g / 1e-4 (torch: g / sqrt(nu))."""
    if name not in CHOICES["optimizer"]:
        raise ValueError(f"optimizer={name!r} is not known; accepted: "
                         f"{', '.join(CHOICES['optimizer'])}")

    def build(learning_rate):
        if name == "adam":
            base = optax.adam(learning_rate)
        else:
            base = optax.rmsprop(learning_rate, decay=0.99, eps=1e-8,
                                 eps_in_sqrt=name == "rmsprop")
        if weight_decay:
            return optax.chain(optax.add_decayed_weights(weight_decay), base)
        return base

    return optax.inject_hyperparams(build)(learning_rate=learning_rate)


def set_learning_rate(opt_state, learning_rate: jax.Array):
    """Returns `opt_state` (of `make_optimizer`) with its learning-rate leaf replaced."""
    hyperparams = dict(opt_state.hyperparams, learning_rate=jnp.asarray(learning_rate, jnp.float32))
    return opt_state._replace(hyperparams=hyperparams)


def gradient_step(loss_fn: Callable[[Any], tuple[jax.Array, Any]], params, opt_state,
                  optimizer: optax.GradientTransformation):
    """One optimiser step minimising `loss_fn(params) -> (loss, aux)`.

    Returns (new params, new optimiser state, loss, aux); the loss and aux are those of the
    params before the step."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, aux
