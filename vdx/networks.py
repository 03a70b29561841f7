"""Actor and twin-critic MLPs (TD3, Fujimoto et al. 2018; paper appendix A, Tables 1-2).

- Actor mu(s): MLP -> tanh, last layer initialised with std 0.01 and zero bias (reference
  protocol), so a new policy outputs actions near 0.
- Twin critics Q1, Q2(s, a): two independent heads created by one `nn.vmap`-ed init (a leading
  axis of size 2 on every parameter), evaluated in one call. Output either linear (UVD: the
  density is unbounded above) or `scale * tanh(x)` (TD3 and HER: [-50, 50], appendix A);
  `TwinCritic.saturated` marks the Q values whose tanh has no slope left.
- Initial weights (`dense`): flax's default or torch.nn.Linear's (the authors' code).

Networks are flax.linen modules; their parameters are plain pytrees and all calls go through
`module.apply({"params": p}, ...)`, so learners stay pure functions over pytrees. Every layer
multiplies at the module's `precision` (`vdx.precision`: "global", "float32", "tf32", "bf16").
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from vdx import precision as precision_lib

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "leaky_relu": lambda x: nn.leaky_relu(x, negative_slope=0.01),  # torch's default slope
    "relu": nn.relu,
    "elu": nn.elu,
    "gelu": nn.gelu,
    "swish": nn.swish,
    "tanh": jnp.tanh,
}

CRITIC_OUTPUTS = ("linear", "tanh")
INITS = ("flax", "torch")
# config.actor_output_init -> Actor.last_layer_std (None: the last layer initialised as the others)
ACTOR_OUTPUT_STD = {"small": 0.01, "network_init": None}
SATURATION_PREACTIVATION = 3.0  # |x| beyond which tanh(x) counts as saturated (slope < 0.01)


def dense(size: int, fan_in: int, init: str, dot_general) -> nn.Dense:
    """One dense layer with `init`ial weights: "flax" (lecun normal kernel, zero bias) or
    "torch" (torch.nn.Linear's default: kernel and bias uniform in +-1/sqrt(fan_in), which is
    kaiming_uniform(a=sqrt(5)); 1/sqrt(3) of flax's kernel standard deviation)."""
    if init == "flax":
        return nn.Dense(size, dot_general=dot_general)
    if init != "torch":
        raise ValueError(f"network_init={init!r}; accepted: {', '.join(INITS)}")
    bound = 1.0 / fan_in ** 0.5

    def bias_init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return nn.Dense(size, dot_general=dot_general,
                    kernel_init=nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform"),
                    bias_init=bias_init)


def activation(name: str) -> Callable[[jax.Array], jax.Array]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation={name!r} is not known; accepted: {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class MLP(nn.Module):
    """Dense layers with `activation` between them; the last layer optionally small-initialised."""

    hidden_sizes: Sequence[int]
    output_size: int
    activation: str = "leaky_relu"
    last_layer_std: float | None = None  # None: the last layer initialised as the others
    precision: str = "global"  # matmul precision of every layer (`vdx.precision.PRECISIONS`)
    initializer: str = "flax"  # initial weights of the layers (`dense`)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation(self.activation)
        dot_general = precision_lib.dot_general(self.precision)
        for size in self.hidden_sizes:
            x = act(dense(size, x.shape[-1], self.initializer, dot_general)(x))
        if self.last_layer_std is None:
            return dense(self.output_size, x.shape[-1], self.initializer, dot_general)(x)
        return nn.Dense(self.output_size, dot_general=dot_general,
                        kernel_init=nn.initializers.normal(self.last_layer_std),
                        bias_init=nn.initializers.zeros)(x)


class Actor(nn.Module):
    """Deterministic policy a = tanh(MLP(s)) in [-1, 1]^action_size."""

    action_size: int
    hidden_sizes: Sequence[int] = (400, 400)
    activation: str = "leaky_relu"
    last_layer_std: float | None = 0.01  # ACTOR_OUTPUT_STD
    precision: str = "global"
    initializer: str = "flax"

    def __call__(self, state: jax.Array) -> jax.Array:
        return jnp.tanh(self.preactivation(state))

    @nn.compact
    def preactivation(self, state: jax.Array) -> jax.Array:
        """x with mu(s) = tanh(x) (`apply(..., method=Actor.preactivation)`)."""
        return MLP(self.hidden_sizes, self.action_size, self.activation,
                   self.last_layer_std, self.precision, self.initializer)(state)


class Critic(nn.Module):
    """One Q head: Q(s, a) = MLP(concat(s, a)), linear or `output_scale * tanh`."""

    hidden_sizes: Sequence[int] = (400, 400)
    activation: str = "leaky_relu"
    output: str = "linear"
    output_scale: float = 50.0
    precision: str = "global"
    initializer: str = "flax"

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        q = MLP(self.hidden_sizes, 1, self.activation, precision=self.precision,
                initializer=self.initializer)(jnp.concatenate([state, action], -1))[..., 0]
        if self.output == "tanh":
            return self.output_scale * jnp.tanh(q)
        if self.output != "linear":
            raise ValueError(f"critic output={self.output!r}; accepted: {', '.join(CRITIC_OUTPUTS)}")
        return q


class TwinCritic(nn.Module):
    """Two independent critics from one vmapped init; returns (2, ...) Q values."""

    hidden_sizes: Sequence[int] = (400, 400)
    activation: str = "leaky_relu"
    output: str = "linear"
    output_scale: float = 50.0
    precision: str = "global"
    initializer: str = "flax"

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        twin = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=2)
        return twin(self.hidden_sizes, self.activation, self.output, self.output_scale,
                    self.precision, self.initializer)(state, action)

    def saturated(self, q: jax.Array) -> jax.Array:
        """1.0 where a `tanh` head's pre-activation x = atanh(q / scale) is beyond
        +-SATURATION_PREACTIVATION (computed from q: tanh is monotonic), else 0.0; its gradient
        there is below 1 - tanh(3)^2 = 0.01 of the slope at 0. Zeros for a linear head."""
        if self.output != "tanh":
            return jnp.zeros_like(q)
        limit = self.output_scale * jnp.tanh(SATURATION_PREACTIVATION)
        return (jnp.abs(q) > limit).astype(jnp.float32)
