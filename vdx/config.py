"""The one configuration schema of vdx (ml_collections), its defaults and the checks of its fields.

Experiment files in `experiments/` start from `base_config()` and override fields; the runner
locks the result (a mistyped key fails with the nearest valid names) and calls
`vdx.train.validate` before anything is compiled: the fields' checks here (`validate_fields`:
types, ranges, `CHOICES`, no NaN), then the learner's own rules (its module's `validate`), the
sweep's names and values (the trainer's) and, when the run places its seeds, the devices
(`vdx.sharding.select`). This module is below the learners (they read `CHOICES`), so it knows
no learner. Defaults are the authors' Fetch settings (reference protocol) where one exists.
"""

from __future__ import annotations

import difflib
import math

import ml_collections

from vdx.networks import ACTIVATIONS, ACTOR_OUTPUT_STD
from vdx.precision import PRECISIONS

# Every field with a fixed set of accepted values, and those values: the one list of each
# (the modules that implement them check against these). The learners are the registry
# `vdx.agents.LEARNERS`; the sweepable names are each learner's `HYPERPARAMETERS` plus the
# trainer's (`vdx.train.hyperparameter_fields`).
CHOICES = {
    # rmsprop: optax's, eps inside the square root; rmsprop_torch: torch's (the authors' code),
    # g / (sqrt(nu) + eps) (vdx/optim.py)
    "optimizer": ("adam", "rmsprop", "rmsprop_torch"),
    "eval_policy": ("online", "target"),  # the evaluated actor: mu / mu' (the authors' code)
    "observation_normalizer": ("", "fetch_slide"),  # network inputs: raw / the authors' Slide one
    "her.reward": ("recomputed", "future_achieved"),  # standard HER / the authors' (agents/her.py)
    "critic_output": ("", "linear", "tanh"),  # "" = the learner's default
    "network_init": ("flax", "torch"),  # dense layers' initial weights (vdx/networks.py)
    "actor_output_init": tuple(ACTOR_OUTPUT_STD),  # the actor's last layer (vdx/networks.py)
    "her.strategy": ("future", "final"),
    "uvd.offset_distribution": ("uniform", "geometric"),
    "demos.variant": ("states", "states+previous_action"),  # vdx.demofile.VARIANTS
    "vdi.critic_loss": ("huber", "squared"),  # authors' code: smooth L1; paper: squared
    "vdi.offset_discount": ("gamma^N", "gamma"),  # code: ratio gamma^N; Algorithm 2: gamma
    "vdi.state_density_on": ("future", "state"),  # d trained on: code / Algorithm 2
    "gail.discriminator_input": ("state", "state_action"),  # D(s) or D(s, a)
    "gail.reward": ("positive", "negative", "logit"),  # -log(1 - D) | log D | log D - log(1 - D)
    # per-network matmul precision (vdx/precision.py): global = config.matmul_precision
    "actor_precision": PRECISIONS,
    "critic_precision": PRECISIONS,
    "flow_precision": PRECISIONS,  # UVD's and VDI's flows (log F, exp(log F) in the target)
    "matmul_precision": ("default", "high", "highest", "bfloat16", "tensorfloat32", "float32",
                         "bfloat16_3x", "fastest"),
}


def base_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.name = ""  # experiment name (runs/<name>/...); set by each experiment file
    c.env_name = "PointMass"
    c.env_kwargs = ml_collections.ConfigDict()  # keyword settings of the env constructor
    c.learner = "uvd"  # a name of vdx.agents.LEARNERS: td3 | her | uvd
    c.seed = 0
    c.num_seeds = 1  # seeds trained side by side in one process (vmap)
    # Per-seed values of sweepable hyper-parameters (one compile serves the grid): a mapping
    # name -> list of num_seeds numbers, e.g. {"critic_lr": [1e-4, 8e-4]}. Names: the learner's
    # hyper-parameters and the exploration noise (vdx.train.hyperparameter_fields).
    c.sweep = ml_collections.ConfigDict()

    # Data collection: one train_step = env_steps_per_train_step steps of num_envs envs, then
    # updates_per_train_step gradient updates.
    c.num_envs = 1
    c.env_steps_per_train_step = 1
    c.updates_per_train_step = 1
    c.update_unroll = 1  # scan unroll of the updates of a train step (speed only, same updates)
    c.num_train_steps = 2_000_000
    c.replay_size = 1_500_000
    c.min_replay_size = 1_000  # no gradient update before this many transitions are stored
    c.batch_size = 512
    c.exploration_noise = 0.1  # Gaussian sigma of the behaviour policy (exp(-2.3))
    c.explore_with_target_policy = True  # the authors' behaviour policy is mu' + noise
    c.random_action_steps = 0  # uniformly random actions for the first steps of each env
    # Learners act in [-1, 1]^A. The env is given the behaviour action clipped to [-1, 1], then
    # mapped affinely onto the env's action range (envs.scale_action: Fujimoto et al.'s TD3
    # max_action * tanh, gymnasium's RescaleAction; the identity where the range is [-1, 1], all
    # envs but Humanoid's [-0.4, 0.4]) when scale_actions, else as is (the authors' VDI, whose
    # demonstrations hold the env's own actions). The replay stores the action clipped (False)
    # or as drawn, policy + noise (True: the authors' asynchronous_replay_agent.py, where MuJoCo
    # clamps ctrl), so the critic also sees actions beyond the range, worth the same.
    c.scale_actions = True
    c.store_unclipped_action = False

    # TD3
    c.gamma = 0.98
    c.tau = 0.01
    c.policy_delay = 2  # an actor step every this many updates (after the burn-in)
    c.target_delay = 2  # Polyak steps of the target actor and critics every this many updates
    c.target_noise = 0.0
    c.target_noise_clip = 0.5
    c.actor_burnin = 10_000  # gradient updates before the actor starts learning
    c.optimizer = "rmsprop"  # adam | rmsprop | rmsprop_torch (the authors' code: torch RMSprop)
    c.actor_lr = 8e-4
    c.critic_lr = 8e-4
    c.actor_hidden = (400, 400)
    c.critic_hidden = (400, 400)
    c.activation = "leaky_relu"
    c.critic_output = ""  # "" = the learner's CRITIC_OUTPUT: tanh for td3/her, linear for uvd
    c.critic_output_scale = 50.0
    # () or (low, high): the critic's TD target y clipped to [low, high] (OpenAI baselines' HER:
    # (-1/(1-gamma), 0), the range of returns of rewards in [-1, 0]; the authors' code: none)
    c.critic_target_clip = ()
    # Initial weights of every dense layer: "flax" (lecun normal kernels, zero biases) or "torch"
    # (torch.nn.Linear's: kernel and bias uniform in +-1/sqrt(fan_in), the authors' networks);
    # the actor's last layer: see actor_output_init
    c.network_init = "flax"
    # The actor's last layer: "small" = N(0, 0.01^2) kernel, zero bias (the reference protocol;
    # the authors' Fetch actors, fetch.py:24) or "network_init" = like every other layer (the
    # authors' VDI PolicyNetwork: vdi_cheetah.py:57-66; vdi_humanoid.py:24-26 comments it out)
    c.actor_output_init = "small"
    # Matmul precision per network (vdx/precision.py): global | float32 | tf32 | bf16
    c.actor_precision = "global"
    c.critic_precision = "global"
    c.flow_precision = "global"
    c.eval_policy = "online"  # online | target: the actor evaluated (and rendered)
    c.observation_normalizer = ""  # "" | fetch_slide: how observations and goals enter networks

    # HER
    c.her = ml_collections.ConfigDict()
    c.her.strategy = "future"  # future | final
    c.her.relabel_probability = 0.8  # (the authors' Fetch code: 1 - 1/her_k = 0.75)
    c.her.reward = "recomputed"  # recomputed (standard HER) | future_achieved (the authors')

    # UVD
    c.uvd = ml_collections.ConfigDict()
    c.uvd.density_window = 50_000  # the short "density" replay memory (most recent transitions)
    c.uvd.sequence_length = 4  # truncation T of the density horizon; 0 = up to the episode end
    c.uvd.offset_distribution = "uniform"  # uniform (weight gamma^j) | geometric
    c.uvd.reward_factor = 0.02
    c.uvd.flow_layers = 6
    c.uvd.flow_hidden = (300, 300)
    c.uvd.flow_random_order = False
    c.uvd.flow_lr = 2e-4
    c.uvd.flow_weight_decay = 1e-5
    c.uvd.flow_target_period = 1  # refresh the frozen target flow every M updates
    c.uvd.average_logits = False
    c.uvd.spatial_smoothing = 0.0  # std of Gaussian noise on the density target
    c.uvd.temporal_smoothing = 0.0
    c.uvd.shuffle_goals = False  # permute goals within each critic batch (authors' UVD on Slide)

    # Demonstrations (vdx/demofile.py) of the imitation learners (vdi, bc): which file, and which of
    # its states (trajectory indices, () = all; every `every`-th step from `offset`; "states" s_t
    # or "states+previous_action" (s_{t+1}, a_t)). Checked before anything compiles.
    c.demos = ml_collections.ConfigDict()
    c.demos.path = ""  # a .npz of `python -m vdx.demos record`; relative: to the cwd, else the repo
    c.demos.trajectories = (0,)
    c.demos.every = 20
    c.demos.offset = 10
    c.demos.variant = "states"

    # VDI (vdx/agents/vdi.py; ../shared/docs/vdi-spec.md): defaults are the authors' code for
    # HalfCheetah; the paper's departures are the other values of the CHOICES fields, optimizer
    # "adam", flow_lr 1e-4 and exploration_decay_updates 25_000.
    c.vdi = ml_collections.ConfigDict()
    c.vdi.flow_lr = 1e-5  # RMSprop of both flows (paper Table 2: 1e-4)
    c.vdi.flow_weight_decay = 1e-5  # density_l2
    c.vdi.flow_layers = 5
    c.vdi.flow_hidden = (400, 400)
    c.vdi.density_window = 500_000  # the short replay memory of the flows
    c.vdi.sequence_length = 4  # truncation T of the offsets; 0 = up to the episode end
    c.vdi.offset_discount = "gamma^N"  # truncated-geometric ratio: gamma**N (N state features)
    c.vdi.spatial_smoothing = 0.1  # std of the noise on the flows' target states
    c.vdi.temporal_smoothing = 0.0  # lambda
    c.vdi.state_density_on = "future"
    c.vdi.density_factor = 4.0  # bound on a demo state's weight mean(d') / d'
    c.vdi.density_burnin = 8_000  # updates before the critic learns (the actor: actor_burnin)
    c.vdi.target_period = 8_000  # refresh F', d' and the demo weights every this many updates
    c.vdi.target_period_early = 5_000  # ... every this many while update < target_early_updates
    c.vdi.target_early_updates = 0
    c.vdi.critic_loss = "huber"
    c.vdi.critic_target_period = 2  # Polyak step of the target critics every this many updates
    c.vdi.critic_output_bias = -1.0  # initial bias of the critics' last layer (Humanoid: 0)
    c.vdi.critic_output_divisor = 10.0  # Q = last layer / this
    c.vdi.exploration_decay_updates = 0  # after this many updates the behaviour sigma becomes
    c.vdi.exploration_decay_noise = 0.1  # ... this (0 = never; code 250_000, paper 25_000)
    c.vdi.normalization_rollouts = 10  # episodes of fresh noisy policies for the state range
    # Weight of mean(x^2) of the actor's pre-tanh outputs x in its loss (not the authors': 0).
    # Its gradient does not vanish where tanh is flat, so it keeps (and brings back) the policy
    # off +-1 (benchmarks/RESULTS.md, "Why the HalfCheetah policy saturates"); sweepable
    c.vdi.actor_preactivation_l2 = 0.0
    # ... of max(|x| - this, 0)^2 instead: 0 penalises every x (the plain l2 above); 3
    # (networks.SATURATION_PREACTIVATION) only the x where tanh's slope is below 0.01, so actions
    # up to tanh(3) = 0.995 cost nothing (the demonstrator's bang-bang actions are mostly at or
    # past it: RESULTS.md, "The preset to 540k updates"); sweepable; > 0 needs the l2 > 0
    c.vdi.actor_preactivation_margin = 0.0
    # ... from this update on; before it the plain l2 (margin 0). At 3 from the start, the one
    # CPU seed tried slid towards +-1 within 1,000 actor updates as with no penalty (RESULTS.md,
    # "The margin from the start"), so the margin is for a policy that walks already (HalfCheetah's
    # preset: 3 from 250k, RESULTS.md, "The margin from 250k")
    c.vdi.actor_preactivation_margin_from = 0

    # GAIL (vdx/agents/gail.py): PPO + GAE on the current train step's rollout (batch_size is the
    # PPO minibatch, actor_lr the Adam lr of policy and value, critic_hidden the value net), the
    # reward from a discriminator between agent and `demos` rows; state range as VDI's
    # (vdi.normalization_rollouts). Defaults: common PPO settings, discriminator as OpenAI
    # baselines' GAIL (100-100 tanh, Adam 3e-4, entropy bonus 1e-3, reward -log(1 - D)).
    c.gail = ml_collections.ConfigDict()
    c.gail.discriminator_input = "state"  # state | state_action
    c.gail.reward = "positive"  # positive: -log(1 - D) | negative: log D | logit
    c.gail.discriminator_hidden = (100, 100)
    c.gail.discriminator_activation = "tanh"
    c.gail.discriminator_lr = 3e-4
    c.gail.discriminator_steps = 1  # Adam steps of D per iteration (baselines' d_step)
    c.gail.discriminator_batch = 0  # agent rows (and as many demo rows) per D step; 0 = k * N
    c.gail.discriminator_entropy = 1e-3  # weight of the Bernoulli entropy bonus (entcoeff)
    c.gail.gradient_penalty = 0.0  # weight of (||grad D(x_hat)|| - 1)^2; 0 = off (DAC: 10)
    c.gail.gae_lambda = 0.97
    c.gail.clip = 0.2
    c.gail.epochs = 10  # passes over the rollout per iteration (minibatches of batch_size)
    c.gail.value_coef = 0.5
    c.gail.entropy_coef = 0.0
    c.gail.max_grad_norm = 0.5  # 0 = no clipping
    c.gail.init_log_std = 0.0
    c.gail.normalize_advantages = True
    c.gail.obs_clip = 5.0  # normalised states clipped to [-obs_clip, obs_clip]

    # Evaluation and bookkeeping (the runner)
    c.eval_every = 10_000  # train steps between evaluations
    c.eval_episodes = 50
    # Checkpoints (the whole state with the replay buffer; written in the background) at the
    # first evaluation after `checkpoint_every` train steps, or when that is 0 after
    # `checkpoint_minutes` of wall clock, since the previous one; always at the last step; with
    # both 0 at every evaluation. A resume replays the steps after the newest one exactly.
    c.checkpoint_every = 0
    c.checkpoint_minutes = 10.0
    c.keep_checkpoints = 3
    c.devices = "all"  # the seed axis sharded over: "all" local devices, a count "2" or ids "0,2"
    c.matmul_precision = "highest"  # JAX default matmul precision (TF32 hurts exp(log F))
    c.wandb = False  # also log to Weights & Biases (needs wandb installed)
    c.wandb_project = "vdx"
    c.wandb_entity = ""  # "" = wandb's default entity
    c.wandb_group = ""  # "" = no group (e.g. one group per figure's sweep)
    c.wandb_tags = ()  # e.g. --config.wandb_tags='("fig2","push")'
    return c


def nearest(name: str, valid) -> str:
    close = difflib.get_close_matches(name, list(valid), n=3, cutoff=0.5)
    return f" (did you mean {', '.join(close)}?)" if close else ""


class ConfigError(ValueError):
    """A configuration field with an impossible value; the message names field, value, accepted."""


def fail(field: str, value, accepted: str):
    """Raises the ConfigError of `field`: 'config.FIELD=VALUE is invalid: ACCEPTED'."""
    raise ConfigError(f"config.{field}={value!r} is invalid: {accepted}")


def number(v) -> bool:
    """A real number (bool is not one)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# Ranges of number fields not checked elsewhere in `validate` (field -> (test, accepted)).
RANGES = {
    "uvd.reward_factor": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
    "exploration_noise": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
    "target_noise": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
    "target_noise_clip": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
    "critic_output_scale": (lambda v: 0 < v < math.inf, "a finite positive number"),
    "uvd.flow_weight_decay": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
    "actor_lr": (lambda v: 0 < v < math.inf, "a finite positive number"),
    "critic_lr": (lambda v: 0 < v < math.inf, "a finite positive number"),
    "uvd.flow_lr": (lambda v: 0 < v < math.inf, "a finite positive number"),
    "seed": (lambda v: isinstance(v, int) and 0 <= v < 2**30, "an integer in [0, 2**30)"),
    "checkpoint_minutes": (lambda v: 0 <= v < math.inf,
                           "a finite number >= 0 (minutes; 0 with checkpoint_every=0: at "
                           "every evaluation)"),
}


def _get(c, path: str):
    for part in path.split("."):
        c = c[part]
    return c


def _leaves(c, prefix=""):
    for k, v in c.items():
        if isinstance(v, (ml_collections.ConfigDict, dict)):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _validate_runner(c: ml_collections.ConfigDict) -> None:
    """No NaN anywhere; the `RANGES`; layer widths; activations."""
    for path, value in _leaves(c):
        if path.startswith("sweep."):
            continue  # per value: vdx.train.validate
        values = value if isinstance(value, (list, tuple)) else (value,)
        if any(isinstance(v, float) and math.isnan(v) for v in values):
            fail(path, value, "accepted: a number (nan is never a valid setting)")
        if path.endswith("_hidden") and not (
                isinstance(value, (list, tuple))
                and all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in value)):
            fail(path, value, "accepted: a tuple of positive layer widths, e.g. (400, 400)")
    for path, (test, accepted) in RANGES.items():
        value = _get(c, path)
        if not number(value) or not test(value):
            fail(path, value, f"accepted: {accepted}")
    clip = c.critic_target_clip
    if not (isinstance(clip, (list, tuple)) and (len(clip) == 0 or (
            len(clip) == 2 and all(number(v) and math.isfinite(v) for v in clip)
            and clip[0] < clip[1]))):
        fail("critic_target_clip", clip, "accepted: () (no clipping) or (low, high) with "
                                         "finite low < high, e.g. (-50.0, 0.0)")
    if c.activation not in ACTIVATIONS:
        fail("activation", c.activation,
             f"accepted: {', '.join(ACTIVATIONS)}{nearest(str(c.activation), ACTIVATIONS)}")
    for field in ("scale_actions", "store_unclipped_action"):
        if not isinstance(c[field], bool):
            fail(field, c[field], "accepted: True or False")
    if c.min_replay_size > c.replay_size:
        fail("min_replay_size", c.min_replay_size,
             f"accepted: at most replay_size={c.replay_size} (training starts once the buffer "
             f"holds this many transitions)")


def validate_fields(c: ml_collections.ConfigDict) -> None:
    """Checks every field on its own terms (types, ranges, `CHOICES`, no NaN), whatever the
    learner; raises ConfigError. The whole validation of a config is `vdx.train.validate`."""
    for field, accepted in CHOICES.items():
        value = c[field] if "." not in field else c[field.split(".")[0]][field.split(".")[1]]
        if value not in accepted:
            fail(field, value, f"accepted: {', '.join(repr(a) if not a else a for a in accepted)}"
                                f"{nearest(str(value), accepted)}")
    for field in ("num_seeds", "num_envs", "env_steps_per_train_step", "updates_per_train_step",
                  "update_unroll",
                  "num_train_steps", "replay_size", "batch_size", "policy_delay", "target_delay",
                  "eval_every",
                  "eval_episodes", "keep_checkpoints", "uvd.density_window", "uvd.flow_layers"):
        value = c[field] if "." not in field else c[field.split(".")[0]][field.split(".")[1]]
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            fail(field, value, "accepted: a positive integer")
    for field in ("min_replay_size", "actor_burnin", "random_action_steps", "checkpoint_every",
                  "uvd.sequence_length", "uvd.flow_target_period", "demos.offset",
                  "vdi.sequence_length", "vdi.density_burnin", "vdi.target_early_updates",
                  "vdi.exploration_decay_updates", "vdi.normalization_rollouts",
                  "vdi.actor_preactivation_margin_from"):
        value = c[field] if "." not in field else c[field.split(".")[0]][field.split(".")[1]]
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            fail(field, value, "accepted: an integer >= 0")
    if c.uvd.flow_target_period < 1:
        fail("uvd.flow_target_period", c.uvd.flow_target_period, "accepted: an integer >= 1")
    if not 0.0 < c.gamma < 1.0:
        fail("gamma", c.gamma, "accepted: a number in (0, 1)")
    if not 0.0 < c.tau <= 1.0:
        fail("tau", c.tau, "accepted: a number in (0, 1]")
    for field in ("actor_lr", "critic_lr"):
        if not c[field] > 0:
            fail(field, c[field], "accepted: a positive number")
    if not c.uvd.flow_lr > 0:
        fail("uvd.flow_lr", c.uvd.flow_lr, "accepted: a positive number")
    if c.exploration_noise < 0:
        fail("exploration_noise", c.exploration_noise, "accepted: a number >= 0")
    if c.replay_size < c.num_envs:
        fail("replay_size", c.replay_size, f"accepted: at least num_envs={c.num_envs}")
    if c.batch_size > max(c.min_replay_size, 1):
        fail("batch_size", c.batch_size,
             f"accepted: at most min_replay_size={c.min_replay_size} (the warm-up must hold a batch)")
    if not 0.0 <= c.her.relabel_probability <= 1.0:
        fail("her.relabel_probability", c.her.relabel_probability, "accepted: a number in [0, 1]")
    if not 0.0 <= c.uvd.temporal_smoothing < 1.0:
        fail("uvd.temporal_smoothing", c.uvd.temporal_smoothing, "accepted: a number in [0, 1)")
    if c.uvd.spatial_smoothing < 0:
        fail("uvd.spatial_smoothing", c.uvd.spatial_smoothing, "accepted: a number >= 0")
    _validate_imitation(c)
    _validate_gail(c)
    _validate_runner(c)


def _validate_imitation(c: ml_collections.ConfigDict) -> None:
    """The `demos` and `vdi` groups (the file itself is read by the learner, before compiling;
    the window's bound for learner vdi: `vdi.validate`)."""
    d, v = c.demos, c.vdi
    if not isinstance(d.path, str):
        fail("demos.path", d.path, "accepted: a path to a .npz demonstration file, or ''")
    trajectories = d.trajectories
    if (not isinstance(trajectories, (tuple, list))
            or not all(isinstance(b, int) and not isinstance(b, bool) and b >= 0
                       for b in trajectories)):
        fail("demos.trajectories", trajectories,
             "accepted: a tuple of trajectory indices >= 0, () = all")
    if not isinstance(d.every, int) or isinstance(d.every, bool) or d.every < 1:
        fail("demos.every", d.every, "accepted: an integer >= 1")
    for field in ("vdi.flow_layers", "vdi.density_window", "vdi.target_period",
                  "vdi.target_period_early", "vdi.critic_target_period"):
        value = v[field.split(".")[1]]
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            fail(field, value, "accepted: a positive integer")
    for field in ("flow_lr", "critic_output_divisor", "density_factor"):
        if not v[field] > 0:
            fail(f"vdi.{field}", v[field], "accepted: a positive number")
    for field in ("flow_weight_decay", "spatial_smoothing", "exploration_decay_noise",
                  "actor_preactivation_l2", "actor_preactivation_margin"):
        if not v[field] >= 0:
            fail(f"vdi.{field}", v[field], "accepted: a number >= 0")
    if v.actor_preactivation_margin > 0 and v.actor_preactivation_l2 == 0:
        fail("vdi.actor_preactivation_margin", v.actor_preactivation_margin,
             "accepted: 0 while vdi.actor_preactivation_l2 is 0 (the margin of a penalty of "
             "weight 0 changes nothing)")
    if not 0.0 <= v.temporal_smoothing < 1.0:
        fail("vdi.temporal_smoothing", v.temporal_smoothing, "accepted: a number in [0, 1)")
    if not all(isinstance(h, int) and h > 0 for h in v.flow_hidden):
        fail("vdi.flow_hidden", v.flow_hidden, "accepted: a tuple of positive layer widths")


def _validate_gail(c: ml_collections.ConfigDict) -> None:
    """The `gail` group (for learner gail the rollout's split into PPO minibatches:
    `gail.validate`)."""
    g = c.gail
    for field in ("discriminator_steps", "epochs"):
        if not isinstance(g[field], int) or isinstance(g[field], bool) or g[field] <= 0:
            fail(f"gail.{field}", g[field], "accepted: a positive integer")
    if not isinstance(g.discriminator_batch, int) or g.discriminator_batch < 0:
        fail("gail.discriminator_batch", g.discriminator_batch,
             "accepted: an integer >= 0 (0 = the whole rollout)")
    for field in ("discriminator_lr", "clip", "obs_clip"):
        if not (number(g[field]) and 0 < g[field] < math.inf):
            fail(f"gail.{field}", g[field], "accepted: a finite positive number")
    for field in ("discriminator_entropy", "gradient_penalty", "value_coef", "entropy_coef",
                  "max_grad_norm"):
        if not (number(g[field]) and 0 <= g[field] < math.inf):
            fail(f"gail.{field}", g[field], "accepted: a finite number >= 0")
    if not (number(g.gae_lambda) and 0.0 <= g.gae_lambda <= 1.0):
        fail("gail.gae_lambda", g.gae_lambda, "accepted: a number in [0, 1]")
    if not (number(g.init_log_std) and abs(g.init_log_std) < math.inf):
        fail("gail.init_log_std", g.init_log_std, "accepted: a finite number")
    if g.discriminator_activation not in ACTIVATIONS:
        fail("gail.discriminator_activation", g.discriminator_activation,
             f"accepted: {', '.join(ACTIVATIONS)}")


VARIANTS = ("", "smoke")


def smoke(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The `smoke` variant: same experiment, tiny networks and a few hundred steps on a CPU."""
    c.actor_hidden = c.critic_hidden = (32, 32)
    c.uvd.flow_hidden = (32, 32)
    c.uvd.flow_layers = 2
    c.num_envs = min(c.num_envs, 4)
    c.env_steps_per_train_step = 1
    c.updates_per_train_step = 1
    c.num_train_steps = 200
    c.replay_size = 8_000
    c.uvd.density_window = 2_000
    c.vdi.flow_hidden = (32, 32)
    c.vdi.flow_layers = 2
    c.vdi.density_window = 2_000
    c.vdi.density_burnin = 0
    c.vdi.target_period = c.vdi.target_period_early = 50
    c.vdi.target_early_updates = 0
    c.vdi.normalization_rollouts = min(c.vdi.normalization_rollouts, 2)
    if c.vdi.actor_preactivation_margin_from:  # a schedule's both sides within the 200 updates
        c.vdi.actor_preactivation_margin_from = 100
    c.batch_size = 32
    c.min_replay_size = 64
    c.actor_burnin = 0
    c.eval_every = 100
    c.eval_episodes = 4
    return c


def variant(c: ml_collections.ConfigDict, arg: str | None) -> ml_collections.ConfigDict:
    """Applies the variant named by the `:arg` of `--config file.py:arg`."""
    arg = arg or ""
    if arg not in VARIANTS:
        raise ConfigError(f"config variant {arg!r} is not known; accepted: "
                          f"{', '.join(repr(v) for v in VARIANTS)}{nearest(arg, VARIANTS)}")
    return smoke(c) if arg == "smoke" else c
