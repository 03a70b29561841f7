"""Universal Value Density Estimation (paper section 3, Algorithm 1, appendix B).

A conditional flow F(x | s, a, g_bar) models the discounted density of the future density target
x = env.density_target(h(s_{t+j+1}), obs_t) (eq. 2); the goal g_bar rides in the context through
the goal-conditioned state s = concat(g_bar, obs). It is trained by weighted maximum likelihood
on the recent window, with offsets j truncated to `sequence_length` steps (appendix B,
"Truncating the time horizon"):

    L_F = -mean_batch w_j * log F(x_{t+j} + eps | s_t, a_t),   eps ~ N(0, smoothing^2)  (spatial
          smoothing, appendix B.2); w_j = gamma^j for uniform offsets, 1 for geometric ones.

The critic regresses towards the density-bounded TD target (eqs. 3-4; the authors' form, see
the reference protocol: no environment reward term):

    y = max(gamma * min_i Q'_i(s', a'),  reward_factor * exp(log F'(x* | s', a')))
    x* = env.density_target(g_bar, obs'),  a' = mu'(s')

with temporal smoothing lambda (appendix B.2): y = lambda * TD + (1 - lambda) * max(TD, F).
log F is the sum of the flow's per-dimension terms, or their mean ("averaging logits",
appendix D) when `average_logits`. F' is a frozen copy of the flow refreshed every M updates
(appendix B.1 "Delayed density updates"; M = 1 is the authors' Fetch setting).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vdx import flows


def flow_nll(flow_params: flows.FlowParams, target: jax.Array, context: jax.Array,
             weight: jax.Array) -> jax.Array:
    """-mean(w * log F(target | context)), log F the full (summed) log density."""
    return -jnp.mean(weight * flows.log_prob(flow_params, target, context, reduce="sum"))


def density_value(flow_params: flows.FlowParams, target: jax.Array, context: jax.Array,
                  reward_factor: jax.Array, average_logits: bool) -> jax.Array:
    """reward_factor * exp(log F(target | context)), the scaled density used as a lower bound."""
    reduce = "mean" if average_logits else "sum"
    return reward_factor * jnp.exp(flows.log_prob(flow_params, target, context, reduce=reduce))


def bounded_target(bootstrap: jax.Array, density: jax.Array,
                   temporal_smoothing: float) -> jax.Array:
    """y = lambda * TD + (1 - lambda) * max(TD, density)   (eqs. 3-4, appendix B.2)."""
    bound = jnp.maximum(bootstrap, density)
    if temporal_smoothing:
        return temporal_smoothing * bootstrap + (1.0 - temporal_smoothing) * bound
    return bound
