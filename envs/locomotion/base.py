"""MuJoCo locomotion (gymnasium's HalfCheetah, Hopper, Walker2d, Ant, Humanoid -v5) on MJX.

The models are gymnasium's -v5 XMLs, copied unchanged into `envs/assets/locomotion_*.xml`. The
semantics are gymnasium's `*_v5.py` (read off gymnasium 1.4.0):

- action: passed to `data.ctrl` as given (not clipped; MuJoCo clamps it to the actuators'
  ctrlrange, and the control cost is computed on the action as given, as gymnasium does), then
  `frame_skip` physics steps (HalfCheetah 5 x 10 ms, Hopper / Walker2d 4 x 2 ms, Ant 5 x 10 ms,
  Humanoid 5 x 3 ms). `action_range` is that ctrlrange (Humanoid [-0.4, 0.4], the others
  [-1, 1]); the trainer maps its learners' [-1, 1] onto it (`envs.scale_action`) unless a
  config passes actions as is (`scale_actions=False`, the authors' VDI).
- observation, reward terms and their default weights, healthy ranges (strict or inclusive
  bounds as in gymnasium), termination when unhealthy, reset noise: as in gymnasium (see each
  class). Velocities for the forward reward use gymnasium's quantities *after* `mj_step`, i.e.
  the body positions / centre of mass held in `mjx.Data` from the last forward evaluation of the
  step (one integrator stage behind qpos), exactly what gymnasium's `data.xpos` / `data.xipos`
  hold; Ant's and Humanoid's contact costs use `cfrc_ext` from `rne_postconstraint` on that same
  data, as gymnasium's `mj_rnePostConstraint` call does.
- `State.done` once `episode_length` (1000) steps are taken (truncation: `terminated=0`) or on
  unhealthy termination (`terminated=1`). `step` never resets (`envs.core.step_with_auto_reset`
  does). Goal-less: `goal_size == 0`, `success == 0`.
- reset: gymnasium's `set_state` (a full `mj_forward`) where the observation reads derived
  quantities; otherwise only the position kinematics (`mjx.kinematics`), all that the first
  step reads (body positions for its velocity; `mjx.step` recomputes the rest). The auto-reset
  evaluates a reset in every step, so this cuts the env step's program by 29% (HalfCheetah).

Departures (measured in tests/test_locomotion.py and docs/design.md, "Locomotion envs"):

- The observation is a pure function of (qpos, qvel, previous action): `observe`. Where it needs
  derived quantities (Ant's contact forces; Humanoid's cinert, cvel, qfrc_actuator, cfrc_ext) they
  are computed by a forward pass at the *new* state; gymnasium reads them from the last integrator
  stage of the step (a few ms stale). qpos / qvel terms are identical.
- Solver: Newton with few iterations (MJX has no PGS, gymnasium's Humanoid uses PGS 50);
  iterations per env in `default_solver`. Integrator: the model's (RK4 except HalfCheetah, Euler)
  unless `integrator="euler"` is asked (4x cheaper, a real change of dynamics; see the doc).
- float32 (MJX) instead of float64.

`physics="mujoco"` swaps the physics for MuJoCo's C library on the host (`mj_step` x frame_skip
and `mj_rnePostConstraint`, float64, the same model and solver settings), called env by env
through `jax.pure_callback`, so the env stays a pure jittable, vmappable function and every
trainer takes it unchanged. It is for machines without an accelerator, where MJX is slow (see
docs/design.md, "Locomotion envs"), and takes observations of qpos, qvel and the previous action
only (no derived quantities). Its step from MJX's state is MJX's step to 1e-4
(tests/test_locomotion.py).

`physics="warp"` steps the same MJX Data through MuJoCo Warp (`mjx.put_model(impl="warp")`, the
Warp kernels MJX calls through JAX's FFI; needs `warp-lang`, `pip install -e '.[warp]'`):
float32 as MJX, for NVIDIA GPUs (it runs on a CPU, slowly, for tests). A batch of its states must
come from a vmapped `reset` (Warp's arrays of contacts are not per env, so states reset one by one
and then stacked are refused), and the auto-reset takes the backend's internal arrays from the
stepped state (`select`). Its contact arrays, one set for all envs of a call, are sized for
`warp_max_envs` envs. Ant's and Humanoid's contact cost reads Warp's own `cfrc_ext` (its step
runs rne_postconstraint; MJX's `rne_postconstraint` is JAX-only), and observations that need a
forward pass (gymnasium's Humanoid and Ant) come from Warp's forward, which ends with it too.

Extra hooks: `physics(state) -> (qpos, qvel)`, `observe(qpos, qvel, previous_action) -> obs`,
`nq`, `nv`, `metrics(state) -> dict` (the reward terms of the last step; they live in
`state.data.metrics` because `envs.core.State` has no metrics field).
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs.core import Env, State, make_state, offscreen_renderer

ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets")

_INTEGRATORS = {"rk4": mujoco.mjtIntegrator.mjINT_RK4, "euler": mujoco.mjtIntegrator.mjINT_EULER}
_CONTACTS = ("all", "floor")
_PHYSICS = ("mjx", "mujoco", "warp")


@struct.dataclass
class LocomotionData:
    """`State.data` of a locomotion env: the MJX physics, the previously executed action (zeros
    after a reset) and the reward terms of the last step (zeros after a reset)."""
    physics: mjx.Data
    previous_action: jax.Array  # (nu,) float32
    metrics: dict[str, jax.Array]  # name -> () float32


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


def _require_warp() -> None:
    """ValueError (one line) unless MJX can run its step through MuJoCo Warp."""
    try:
        from mujoco.mjx import warp as mjx_warp  # (its import prints nothing when warp is there)
    except ImportError as e:
        raise ValueError(f"physics='warp' needs mujoco-mjx's MuJoCo Warp backend ({e}); "
                         "accepted: physics='mjx' or 'mujoco'") from None
    if not mjx_warp.WARP_INSTALLED:
        raise ValueError("physics='warp' needs the warp-lang package (pip install -e '.[warp]'); "
                         "accepted without it: physics='mjx' or 'mujoco'")
    # warnings and errors only: at its default level Warp prints a line per kernel it loads
    # (about 60 for a locomotion step) in every process, into the runner's console
    mjx_warp.warp.config.log_level = max(mjx_warp.warp.config.log_level,
                                         mjx_warp.warp.LOG_WARNING)


def _warp_model(mj_model: mujoco.MjModel, contact_forces: bool) -> mjx.Model:
    """MJX's Model on MuJoCo Warp (`mjx.put_model(impl="warp")`). With `contact_forces` Warp's
    step and forward end with its own rne_postconstraint, so `Data._impl.cfrc_ext` holds what the
    C path's `mj_rnePostConstraint` after `mj_step` (or `mj_forward`) gives (Ant's and
    Humanoid's contact cost and observation; MJX's `rne_postconstraint` runs on its JAX physics
    only). Warp's lines for reaching the solver's and the line search's iteration caps are off:
    the presets cap them (`default_solver`), and MJX's JAX physics meets the same caps without a
    word (1,148 and 927 such lines in one 9-minute GPU call, 2026-12-25); its overflow lines stay
    on."""
    from mujoco.mjx.third_party import mujoco_warp as mjw  # (warp-lang only: `_require_warp`)
    model = mjx.put_model(mj_model, impl="warp")
    caps = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
    option = model.opt._impl.replace(run_rne_postconstraint=bool(contact_forces),
                                     warn_overflow=model.opt._impl.warn_overflow & ~caps)
    return model.replace(opt=model.opt.replace(_impl=option))


def _field(data: mjx.Data, name: str) -> jax.Array:
    """A derived Data field (cinert, cfrc_ext): `data._impl.<name>` on mujoco-mjx >= 3.3.3's
    JAX backend (direct access is deprecated there), `data.<name>` on older versions."""
    impl = getattr(data, "_impl", None)
    return getattr(impl, name) if impl is not None and hasattr(impl, name) else getattr(data,
                                                                                          name)


class LocomotionEnv(Env):
    """One gymnasium -v5 locomotion task on MJX; subclasses fix the task.

    Settings common to every task are keyword arguments of `__init__`; task-specific ones (reward
    weights, healthy ranges, observation switches) are the keys of the class's `defaults`, with
    gymnasium's default values, and are passed as keyword arguments too.
    """

    episode_length = 1000
    # Set by subclasses.
    xml: str
    total_mass: float | None = None  # the model's masses scaled to this total after loading
    frame_skip: int
    defaults: dict[str, Any]
    default_solver: tuple[int, int]  # Newton (iterations, line-search iterations)
    reset_noise_scale_default: float
    qvel_noise: str  # "uniform" (U(-s, s)) or "normal" (s * N(0, 1)), as gymnasium's reset_model
    metric_names: tuple[str, ...]

    def __init__(self, *, previous_action: bool = False, episode_length: int = 1000,
                 reset_noise_scale: float | None = None, integrator: str | None = None,
                 solver_iterations: int | None = None, ls_iterations: int | None = None,
                 contacts: str = "all", physics: str = "mjx", warp_max_envs: int = 8192,
                 **task_settings):
        """Settings (defaults are gymnasium's unless said otherwise):

        previous_action: append the previously executed action (zeros after a reset) to the
            observation (the paper's "states + previous action" variant).
        episode_length: steps before truncation (done=1, terminated=0), 1000.
        reset_noise_scale: scale of the reset noise on qpos and qvel (per task, gymnasium's).
        integrator: "rk4" or "euler"; default the model's (RK4; HalfCheetah: Euler).
        solver_iterations / ls_iterations: MuJoCo Newton solver iterations and line-search
            iterations; default per task (`default_solver`; gymnasium's C MuJoCo uses 100 / 50,
            Humanoid PGS 50).
        contacts: "all" (the model's collision pairs) or "floor" (only geom-floor contacts; drops
            Hopper's and Humanoid's self-collisions, which the other models do not have).
        physics: "mjx" (the JAX physics, on any device), "mujoco" (MuJoCo's C library on the
            host, through `jax.pure_callback`: the same model and solver settings in float64,
            for training on a machine without an accelerator, where MJX is tens of times
            slower; observations of qpos, qvel and the previous action only) or "warp" (MJX
            through MuJoCo Warp, for NVIDIA GPUs; needs warp-lang; observations of qpos, qvel
            and the previous action only).
        warp_max_envs: physics="warp" only: the most envs one call steps (every seed's and the
            evaluation's together), 8192. MuJoCo Warp's contact arrays are one for all envs of
            a call, sized at construction: MuJoCo Warp's per-env default (48 here) times this.
            Past it contacts are dropped, which Warp reports as "broadphase overflow" lines
            (a 64-env batch on the one-env default did, 2026-12-25: benchmarks/RESULTS.md).
        **task_settings: the task's `defaults` (reward weights, healthy ranges, observation
            switches, `terminate_when_unhealthy`, ...).
        """
        unknown = sorted(set(task_settings) - set(self.defaults))
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown setting {unknown[0]!r}; accepted: "
                             + ", ".join(["previous_action", "episode_length", "reset_noise_scale",
                                          "integrator", "solver_iterations", "ls_iterations",
                                          "contacts", "physics", "warp_max_envs",
                                          *sorted(self.defaults)]))
        self.settings = {**self.defaults, **task_settings}
        self.previous_action = bool(previous_action)
        self.episode_length = int(episode_length)
        if self.episode_length < 1:
            raise ValueError(f"episode_length={episode_length!r} must be >= 1")
        self.reset_noise_scale = float(self.reset_noise_scale_default if reset_noise_scale is None
                                       else reset_noise_scale)
        if integrator is not None and integrator not in _INTEGRATORS:
            raise ValueError(f"integrator={integrator!r}; accepted: {', '.join(_INTEGRATORS)}")
        if contacts not in _CONTACTS:
            raise ValueError(f"contacts={contacts!r}; accepted: {', '.join(_CONTACTS)}")
        self.contacts = contacts
        if physics not in _PHYSICS:
            raise ValueError(f"physics={physics!r}; accepted: {', '.join(_PHYSICS)}")
        self.physics_backend = physics
        if int(warp_max_envs) != warp_max_envs or warp_max_envs < 1:
            raise ValueError(f"warp_max_envs={warp_max_envs!r}; accepted: a whole number >= 1")
        self.warp_max_envs = int(warp_max_envs)
        it, ls = self.default_solver
        self.solver_iterations = int(it if solver_iterations is None else solver_iterations)
        self.ls_iterations = int(ls if ls_iterations is None else ls_iterations)
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError(f"solver_iterations={self.solver_iterations} and ls_iterations="
                             f"{self.ls_iterations} must be >= 1")
        self._check_settings()
        if physics == "mujoco" and self.needs_forward:
            raise ValueError(f"physics={physics!r}: {type(self).__name__}'s observation with these "
                             "settings needs a forward pass (cinert, cvel, qfrc_actuator or "
                             "cfrc_ext); accepted: physics='mjx', or every "
                             "include_*_in_observation setting False")
        if physics == "warp":
            _require_warp()

        mj_model = mujoco.MjModel.from_xml_path(os.path.join(ASSETS, self.xml))
        if self.total_mass is not None:  # the deprecated compiler settotalmass, after loading
            mujoco.mj_setTotalmass(mj_model, self.total_mass)
            mujoco.mj_setConst(mj_model, mujoco.MjData(mj_model))
        if integrator is not None:
            mj_model.opt.integrator = _INTEGRATORS[integrator]
        self.integrator = {v: k for k, v in _INTEGRATORS.items()}[int(mj_model.opt.integrator)]
        mj_model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        mj_model.opt.iterations = self.solver_iterations
        mj_model.opt.ls_iterations = self.ls_iterations
        if contacts == "floor":
            body_geoms = mj_model.geom_bodyid != 0
            mj_model.geom_conaffinity[body_geoms] = 0
        self.mj_model = mj_model
        if physics == "warp":  # (Warp's make_data takes the MjModel; its default naconmax is
            # its per-env default for one env)
            self.mjx_model = _warp_model(mj_model, self.reward_reads_contact_forces
                                         or self.needs_forward)
            per_env = mjx.make_data(mj_model, impl="warp")._impl.naconmax
            self._data0 = mjx.make_data(mj_model, impl="warp",
                                        naconmax=per_env * self.warp_max_envs)
        else:
            self.mjx_model = mjx.put_model(mj_model)
            self._data0 = mjx.make_data(self.mjx_model)
        self._init_qpos = np.asarray(mj_model.qpos0, np.float32)
        self._init_qvel = np.zeros(mj_model.nv, np.float32)
        self.dt = float(mj_model.opt.timestep * self.frame_skip)
        self._renderer = None

    def _check_settings(self) -> None:
        """Validates task settings (subclasses extend)."""

    # ----------------------------------------------------------------------------------- sizes
    @property
    def action_size(self) -> int:
        return int(self.mj_model.nu)

    @property
    def constraint_observation(self) -> tuple[int, int] | None:
        """(start, stop) of the observation features read from the constraint solve (contact
        forces, `cfrc_ext`), or None. Newton's few iterations start from the previous step's
        accelerations (warm start), so a recomputation from (qpos, qvel) alone reproduces these
        only to the solver's accuracy (vdx.demofile checks them more loosely)."""
        parts = self._observation_parts()
        return None if parts is None else _part_span(parts, "cfrc_ext")

    def _observation_parts(self) -> tuple[tuple[str, int], ...] | None:
        """(name, size) of the observation's parts in order, where a task reads its observation
        by name (Ant, Humanoid); None where it does not, and none is read from the constraint
        solve."""
        return None

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    @property
    def action_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of gymnasium's action space (the actuators' ctrlrange)."""
        r = np.asarray(self.mj_model.actuator_ctrlrange, np.float32)
        return r[:, 0], r[:, 1]

    # ------------------------------------------------------------------------ task hooks (abc)
    needs_forward = False  # whether the observation needs a forward pass (derived quantities)
    # whether the reward reads the contact forces (cfrc_ext: `mjx.rne_postconstraint` on the JAX
    # physics, Warp's step's own under physics="warp", the host's on "mujoco")
    reward_reads_contact_forces = False

    def _base_obs(self, qpos: jax.Array, qvel: jax.Array, data: mjx.Data | None) -> jax.Array:
        """The task's observation without the previous action; `data` is a forward-evaluated
        (and `rne_postconstraint`-ed) Data at (qpos, qvel) when `needs_forward`, else None."""
        raise NotImplementedError

    def _xy(self, data: mjx.Data) -> jax.Array:
        """The (x,) or (x, y) position whose finite difference is the forward velocity."""
        return data.qpos[:1]

    def _healthy(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
        """1.0 where the state is healthy (float32 scalar)."""
        return jnp.ones((), jnp.float32)

    def _terms(self, before: mjx.Data, after: mjx.Data, action: jax.Array,
               healthy: jax.Array) -> dict[str, jax.Array]:
        """Reward terms (signed, summing to the reward) and logged quantities."""
        raise NotImplementedError

    reward_names: tuple[str, ...] = ()

    # ------------------------------------------------------------------------- observation
    def _forwarded(self, qpos, qvel, ctrl) -> mjx.Data:
        d = self._data0.replace(qpos=_f32(qpos), qvel=_f32(qvel), ctrl=_f32(ctrl))
        return self._with_cfrc_ext(mjx.forward(self.mjx_model, d))

    def _with_cfrc_ext(self, data: mjx.Data) -> mjx.Data:
        """`data` with `cfrc_ext` (gymnasium's `mj_rnePostConstraint`) for its state: MJX's
        `rne_postconstraint` on the JAX physics; as it is on "mujoco" (the host computed it,
        `_mujoco_step`) and on "warp" (Warp's step and forward end with their own,
        `_warp_model`)."""
        if self.physics_backend in ("mujoco", "warp"):
            return data
        return mjx.rne_postconstraint(self.mjx_model, data)

    def _kinematics(self, qpos, qvel) -> mjx.Data:
        """A Data at (qpos, qvel) with only the position kinematics evaluated (`mjx.kinematics`:
        xpos, xipos, ...), what a reset needs when the observation reads no derived quantity:
        `mjx.step` recomputes everything else from (qpos, qvel, ctrl, qacc_warmstart), and the
        first step's velocity reads the body positions, as the C physics' reset does
        (`_mujoco_kinematics`). A full forward pass here would double the env step's program
        (it runs in every auto-reset step) for fields nothing reads."""
        d = self._data0.replace(qpos=_f32(qpos), qvel=_f32(qvel))
        return mjx.kinematics(self.mjx_model, d)

    def _obs(self, qpos, qvel, previous_action, data) -> jax.Array:
        obs = self._base_obs(_f32(qpos), _f32(qvel), data)
        if self.previous_action:
            obs = jnp.concatenate([obs, _f32(previous_action)])
        return _f32(obs)

    def observe(self, qpos: jax.Array, qvel: jax.Array, previous_action: jax.Array) -> jax.Array:
        """This env variant's observation of the physical state (qpos, qvel) reached by executing
        `previous_action` (zeros after a reset); pure, jittable, unbatched. `step` and `reset`
        return exactly this."""
        data = self._forwarded(qpos, qvel, previous_action) if self.needs_forward else None
        return self._obs(qpos, qvel, previous_action, data)

    def physics(self, state: State) -> tuple[jax.Array, jax.Array]:
        """(qpos, qvel) of an unbatched state."""
        return state.data.physics.qpos, state.data.physics.qvel

    def metrics(self, state: State) -> dict[str, jax.Array]:
        """Reward terms and logged quantities of the step that produced `state`."""
        return state.data.metrics

    # ------------------------------------------------------------------------------ reset/step
    def select(self, condition: jax.Array, on_true: State, on_false: State) -> State:
        """`Env.select`; under physics="warp" the backend's internal arrays (`Data._impl`:
        contacts, constraint rows, derived fields), which `mjx.step` recomputes from qpos, qvel,
        ctrl and the warm start, are `on_false`'s (the stepped state): chosen leaf by leaf they
        leak tracers out of Warp's FFI call in a scanned rollout (UnexpectedTracerError;
        benchmarks/warp_probe.py)."""
        chosen = super().select(condition, on_true, on_false)
        if self.physics_backend != "warp":
            return chosen
        physics = chosen.data.physics.replace(_impl=on_false.data.physics._impl)
        return chosen.replace(data=chosen.data.replace(physics=physics))

    def reset(self, key: jax.Array) -> State:
        key, kq, kv = jax.random.split(key, 3)
        s = self.reset_noise_scale
        qpos = self._init_qpos + jax.random.uniform(kq, (self.nq,), jnp.float32, -s, s)
        if self.qvel_noise == "uniform":
            qvel = self._init_qvel + jax.random.uniform(kv, (self.nv,), jnp.float32, -s, s)
        else:
            qvel = self._init_qvel + s * jax.random.normal(kv, (self.nv,), jnp.float32)
        return self.reset_to(qpos, qvel, key)

    def reset_to(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array) -> State:
        """The episode start at (qpos, qvel): controls zero, kinematics evaluated (gymnasium's
        `set_state`), previous action zeros, metrics zeros."""
        zeros = jnp.zeros(self.action_size, jnp.float32)
        if self.physics_backend == "mujoco":
            d = self._mujoco_kinematics(qpos, qvel)
        elif self.needs_forward:
            d = self._forwarded(qpos, qvel, zeros)
        else:
            d = self._kinematics(qpos, qvel)
        # (qpos, qvel) as given, in the observation and the state: mjx.forward returns qpos with
        # its quaternions normalised, gymnasium keeps (and observes) them as set; both normalise
        # them in the first step
        d = d.replace(qpos=_f32(qpos), qvel=_f32(qvel),
                      qacc_warmstart=jnp.zeros_like(d.qacc_warmstart))
        obs = self._obs(d.qpos, d.qvel, zeros, d if self.needs_forward else None)
        metrics = {k: jnp.zeros((), jnp.float32) for k in self.metric_names}
        metrics["x_position"] = d.qpos[0]
        data = LocomotionData(physics=d, previous_action=zeros, metrics=metrics)
        return make_state(data, obs, jnp.zeros(0), jnp.zeros(0), key)

    def step(self, state: State, action: jax.Array) -> State:
        action = _f32(action)
        before = state.data.physics
        if self.physics_backend == "mujoco":
            d = self._mujoco_step(before, action)
        else:
            d = before.replace(ctrl=action)
            d = jax.lax.fori_loop(0, self.frame_skip, lambda _, x: mjx.step(self.mjx_model, x),
                                  d)
        healthy = self._healthy(d.qpos, d.qvel)
        terms = self._terms(before, d, action, healthy)
        reward = sum(terms[k] for k in self.reward_names)
        metrics = {k: _f32(terms[k]) for k in self.metric_names}
        terminate = self.settings.get("terminate_when_unhealthy", False)
        terminated = (1.0 - healthy) if terminate else jnp.zeros((), jnp.float32)
        step_count = state.step_count + 1
        done = jnp.maximum(terminated, (step_count >= self.episode_length).astype(jnp.float32))
        obs = self.observe(d.qpos, d.qvel, action)
        data = LocomotionData(physics=d, previous_action=action, metrics=metrics)
        return make_state(data, obs, state.achieved_goal, state.desired_goal, state.key,
                          reward=reward, done=done, terminated=terminated, step_count=step_count)

    # ------------------------------------------------------------- physics="mujoco" (C, host)
    def _stale_cfrc_ext(self, data: mjx.Data) -> jax.Array:
        """gymnasium's `cfrc_ext` for the contact cost: `mj_rnePostConstraint` on the Data the
        last `mj_step` left."""
        return _field(self._with_cfrc_ext(data), "cfrc_ext")

    def _host_step(self, qpos, qvel, warmstart, ctrl):
        """`frame_skip` mj_step calls and mj_rnePostConstraint per env, on batched numpy
        arrays (any leading shape): (qpos, qvel, qacc_warmstart, xpos, xipos, cfrc_ext)."""
        m = self.mj_model
        d = mujoco.MjData(m)  # per call: callbacks run on XLA's threads
        lead = qpos.shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        flat = [np.asarray(x, np.float64).reshape(n, -1) for x in (qpos, qvel, warmstart, ctrl)]
        out = [np.empty((n, *shape), np.float32) for shape in self._host_shapes()]
        for i in range(n):
            d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.ctrl[:] = (x[i] for x in flat)
            mujoco.mj_step(m, d, nstep=self.frame_skip)
            mujoco.mj_rnePostConstraint(m, d)
            for o, v in zip(out, (d.qpos, d.qvel, d.qacc_warmstart, d.xpos, d.xipos,
                                  d.cfrc_ext)):
                o[i] = v
        return tuple(o.reshape(*lead, *o.shape[1:]) for o in out)

    def _host_shapes(self) -> tuple[tuple[int, ...], ...]:
        nb = self.mj_model.nbody
        return (self.nq,), (self.nv,), (self.nv,), (nb, 3), (nb, 3), (nb, 6)

    def _host_kinematics(self, qpos):
        """mj_kinematics per env (body positions for the first step's velocity): (xpos, xipos)."""
        m = self.mj_model
        d = mujoco.MjData(m)  # per call: callbacks run on XLA's threads
        lead = qpos.shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        q = np.asarray(qpos, np.float64).reshape(n, -1)
        nb = m.nbody
        xpos, xipos = np.empty((n, nb, 3), np.float32), np.empty((n, nb, 3), np.float32)
        for i in range(n):
            d.qpos[:] = q[i]
            mujoco.mj_kinematics(m, d)
            xpos[i], xipos[i] = d.xpos, d.xipos
        return xpos.reshape(*lead, nb, 3), xipos.reshape(*lead, nb, 3)

    def _with_host_fields(self, qpos, qvel, warmstart, xpos, xipos, cfrc_ext) -> mjx.Data:
        """An mjx.Data holding the fields the rewards, the healthy check and the observation read
        (qpos, qvel, the warm start, xpos, xipos, cfrc_ext); the others stay at make_data's."""
        d = self._data0
        return d.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warmstart, xpos=xpos, xipos=xipos,
                         _impl=d._impl.replace(cfrc_ext=cfrc_ext))

    def _mujoco_step(self, before: mjx.Data, action: jax.Array) -> mjx.Data:
        shapes = tuple(jax.ShapeDtypeStruct(s, jnp.float32) for s in self._host_shapes())
        fields = jax.pure_callback(self._host_step, shapes, before.qpos, before.qvel,
                                   before.qacc_warmstart, action, vmap_method="broadcast_all")
        return self._with_host_fields(*fields)

    def _mujoco_kinematics(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
        nb = self.mj_model.nbody
        shapes = (jax.ShapeDtypeStruct((nb, 3), jnp.float32),) * 2
        xpos, xipos = jax.pure_callback(self._host_kinematics, shapes, _f32(qpos),
                                        vmap_method="broadcast_all")
        d = self._data0
        return self._with_host_fields(_f32(qpos), _f32(qvel), jnp.zeros_like(d.qacc_warmstart),
                                      xpos, xipos, jnp.zeros_like(_field(d, "cfrc_ext")))

    # ---------------------------------------------------------------------------------- render
    camera: dict = {"distance": 4.0}  # gymnasium's DEFAULT_CAMERA_CONFIG (tracking omitted)

    def render(self, state: State, width: int = 480, height: int = 480) -> np.ndarray:
        """An RGB frame (height, width, 3) uint8 of one unbatched state, the camera following the
        root body. Needs an OpenGL context (MUJOCO_GL=egl or osmesa on a headless machine)."""
        model = self.mj_model
        data = mujoco.MjData(model)
        qpos, qvel = self.physics(state)
        data.qpos[:] = np.asarray(qpos, np.float64)
        data.qvel[:] = np.asarray(qvel, np.float64)
        mujoco.mj_forward(model, data)
        self._renderer = offscreen_renderer(type(self).__name__, model, self._renderer, width,
                                            height)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = 1
        cam.distance = self.camera.get("distance", 4.0)
        cam.elevation = self.camera.get("elevation", -20.0)
        cam.azimuth = self.camera.get("azimuth", 90.0)
        self._renderer.update_scene(data, camera=cam)
        return self._renderer.render()


# ------------------------------------------------------------------------------------- tasks
def _part_span(parts, name: str) -> tuple[int, int] | None:
    """(start, stop) of the part called `name` in an observation of `parts` ((name, size) in
    order), or None where it is not observed."""
    start = 0
    for part, size in parts:
        if part == name:
            return start, start + size
        start += size
    return None


def _between(x, lo, hi, inclusive=False) -> jax.Array:
    if inclusive:
        return (x >= lo) & (x <= hi)
    return (x > lo) & (x < hi)


class HalfCheetah(LocomotionEnv):
    """HalfCheetah-v5: obs qpos[1:] (8) + qvel (9) = 17-D; reward
    `forward_reward_weight * x_velocity - ctrl_cost_weight * |a|^2`; never terminates.

    `observation="no_x_velocity"` drops qvel[0] (obs index 8, the root x-velocity the reward is
    computed from): the paper's HalfCheetah-NonExploitable (16-D)."""
    xml = "locomotion_half_cheetah.xml"
    total_mass = 14.0  # gymnasium's settotalmass="14"
    frame_skip = 5
    defaults = dict(forward_reward_weight=1.0, ctrl_cost_weight=0.1, observation="gymnasium")
    default_solver = (4, 8)
    reset_noise_scale_default = 0.1
    qvel_noise = "normal"
    reward_names = ("reward_forward", "reward_ctrl")
    metric_names = ("reward_forward", "reward_ctrl", "x_position", "x_velocity")

    def _check_settings(self):
        if self.settings["observation"] not in ("gymnasium", "no_x_velocity"):
            raise ValueError(f"observation={self.settings['observation']!r}; accepted: "
                             "gymnasium, no_x_velocity")

    def _base_obs(self, qpos, qvel, data):
        if self.settings["observation"] == "no_x_velocity":
            return jnp.concatenate([qpos[1:], qvel[1:]])
        return jnp.concatenate([qpos[1:], qvel])

    def _terms(self, before, after, action, healthy):
        xv = (after.qpos[0] - before.qpos[0]) / self.dt
        s = self.settings
        return dict(reward_forward=s["forward_reward_weight"] * xv,
                    reward_ctrl=-s["ctrl_cost_weight"] * jnp.sum(action ** 2),
                    x_position=after.qpos[0], x_velocity=xv)


class _Planar(LocomotionEnv):
    """Hopper / Walker2d: obs qpos[1:] + clip(qvel, -10, 10); reward forward + healthy - ctrl."""
    frame_skip = 4
    default_solver = (4, 8)
    reset_noise_scale_default = 5e-3
    qvel_noise = "uniform"
    reward_names = ("reward_forward", "reward_ctrl", "reward_survive")
    metric_names = ("reward_forward", "reward_ctrl", "reward_survive", "x_position",
                    "x_velocity")
    camera = {"distance": 3.0, "elevation": -20.0}

    def _base_obs(self, qpos, qvel, data):
        return jnp.concatenate([qpos[1:], jnp.clip(qvel, -10.0, 10.0)])

    def _terms(self, before, after, action, healthy):
        xv = (after.qpos[0] - before.qpos[0]) / self.dt
        s = self.settings
        return dict(reward_forward=s["forward_reward_weight"] * xv,
                    reward_ctrl=-s["ctrl_cost_weight"] * jnp.sum(action ** 2),
                    reward_survive=s["healthy_reward"] * healthy,
                    x_position=after.qpos[0], x_velocity=xv)


class Hopper(_Planar):
    """Hopper-v5: 11-D obs; healthy while all of (qpos, qvel)[2:] in (-100, 100), z = qpos[1]
    in (0.7, inf), angle = qpos[2] in (-0.2, 0.2) (strict)."""
    xml = "locomotion_hopper.xml"
    defaults = dict(forward_reward_weight=1.0, ctrl_cost_weight=1e-3, healthy_reward=1.0,
                    terminate_when_unhealthy=True, healthy_state_range=(-100.0, 100.0),
                    healthy_z_range=(0.7, float("inf")), healthy_angle_range=(-0.2, 0.2))

    def _healthy(self, qpos, qvel):
        s = self.settings
        state = jnp.concatenate([qpos, qvel])[2:]
        ok = jnp.all(_between(state, *s["healthy_state_range"]))
        ok &= _between(qpos[1], *s["healthy_z_range"]) & _between(qpos[2],
                                                                   *s["healthy_angle_range"])
        return ok.astype(jnp.float32)


class Walker2d(_Planar):
    """Walker2d-v5 (model walker2d_v5.xml): 17-D obs; healthy while z = qpos[1] in (0.8, 2.0)
    and angle = qpos[2] in (-1, 1) (strict)."""
    xml = "locomotion_walker2d.xml"
    defaults = dict(forward_reward_weight=1.0, ctrl_cost_weight=1e-3, healthy_reward=1.0,
                    terminate_when_unhealthy=True, healthy_z_range=(0.8, 2.0),
                    healthy_angle_range=(-1.0, 1.0))
    camera = {"distance": 4.0, "elevation": -20.0}

    def _healthy(self, qpos, qvel):
        s = self.settings
        ok = _between(qpos[1], *s["healthy_z_range"]) & _between(qpos[2],
                                                                  *s["healthy_angle_range"])
        return ok.astype(jnp.float32)


class Ant(LocomotionEnv):
    """Ant-v5: obs qpos[2:] (13) + qvel (14) + clip(cfrc_ext[1:], -1, 1) (78) = 105-D; reward
    forward (torso xy velocity from `xpos`) + healthy - ctrl - contact (5e-4 * |clip(cfrc_ext)|^2);
    healthy while finite and z in [0.2, 1.0] (inclusive)."""
    xml = "locomotion_ant.xml"
    frame_skip = 5
    reward_reads_contact_forces = True
    defaults = dict(forward_reward_weight=1.0, ctrl_cost_weight=0.5, contact_cost_weight=5e-4,
                    healthy_reward=1.0, main_body=1, terminate_when_unhealthy=True,
                    healthy_z_range=(0.2, 1.0), contact_force_range=(-1.0, 1.0),
                    include_cfrc_ext_in_observation=True)
    default_solver = (8, 8)
    reset_noise_scale_default = 0.1
    qvel_noise = "normal"
    reward_names = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive")
    metric_names = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive",
                    "x_position", "y_position", "x_velocity", "y_velocity")

    @property
    def needs_forward(self):
        return bool(self.settings["include_cfrc_ext_in_observation"])

    def _observation_parts(self):
        """(name, size) of the observation's parts in order: `_base_obs` reads them, and
        `constraint_observation` locates cfrc_ext among them."""
        parts = (("qpos[2:]", self.nq - 2), ("qvel", self.nv))
        if self.needs_forward:
            parts += (("cfrc_ext", 6 * (self.mj_model.nbody - 1)),)
        return parts

    def _contact_forces(self, data):
        return jnp.clip(_field(data, "cfrc_ext"), *self.settings["contact_force_range"])

    def _base_obs(self, qpos, qvel, data):
        read = {"qpos[2:]": lambda: qpos[2:], "qvel": lambda: qvel,
                "cfrc_ext": lambda: self._contact_forces(data)[1:].ravel()}
        return jnp.concatenate([read[name]() for name, _ in self._observation_parts()])

    def _xy(self, data):
        return data.xpos[self.settings["main_body"], :2]

    def _healthy(self, qpos, qvel):
        finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
        return (finite & _between(qpos[2], *self.settings["healthy_z_range"],
                                  inclusive=True)).astype(jnp.float32)

    def _terms(self, before, after, action, healthy):
        s = self.settings
        v = (self._xy(after) - self._xy(before)) / self.dt
        contact_forces = jnp.clip(self._stale_cfrc_ext(after), *s["contact_force_range"])
        return dict(reward_forward=s["forward_reward_weight"] * v[0],
                    reward_ctrl=-s["ctrl_cost_weight"] * jnp.sum(action ** 2),
                    reward_contact=-s["contact_cost_weight"] * jnp.sum(contact_forces ** 2),
                    reward_survive=s["healthy_reward"] * healthy,
                    x_position=after.qpos[0], y_position=after.qpos[1],
                    x_velocity=v[0], y_velocity=v[1])


class Humanoid(LocomotionEnv):
    """Humanoid-v5: obs qpos[2:] (22) + qvel (23) + cinert[1:] (130) + cvel[1:] (78) +
    qfrc_actuator[6:] (17) + cfrc_ext[1:] (78) = 348-D; reward 1.25 * (centre-of-mass x velocity,
    from `xipos`) + 5 * healthy - 0.1 * |ctrl|^2 - min(5e-7 * |cfrc_ext|^2, 10); healthy while
    qpos[2] in (1, 2) (strict).

    `observation="no_xy"`: qpos[2:] + qvel[2:] (43-D), the paper's Humanoid-NonExploitable. With
    `survive_reward_always=True` the healthy reward is paid on every step (gym Humanoid-v2's
    alive bonus, the authors' base env) and `fall_penalty` is subtracted on every unhealthy step;
    with the authors' values (True, 5) the net reward equals gymnasium-v5's with termination off.
    """
    xml = "locomotion_humanoid.xml"
    frame_skip = 5
    reward_reads_contact_forces = True
    defaults = dict(forward_reward_weight=1.25, ctrl_cost_weight=0.1, contact_cost_weight=5e-7,
                    contact_cost_range=(-float("inf"), 10.0), healthy_reward=5.0,
                    terminate_when_unhealthy=True, healthy_z_range=(1.0, 2.0),
                    include_cinert_in_observation=True, include_cvel_in_observation=True,
                    include_qfrc_actuator_in_observation=True,
                    include_cfrc_ext_in_observation=True, observation="gymnasium",
                    survive_reward_always=False, fall_penalty=0.0)
    default_solver = (4, 8)
    reset_noise_scale_default = 1e-2
    qvel_noise = "uniform"
    reward_names = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive",
                    "reward_fall")
    metric_names = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive",
                    "reward_fall", "x_position", "y_position", "x_velocity", "y_velocity")
    camera = {"distance": 4.0, "elevation": -20.0}

    def _check_settings(self):
        if self.settings["observation"] not in ("gymnasium", "no_xy"):
            raise ValueError(f"observation={self.settings['observation']!r}; accepted: "
                             "gymnasium, no_xy")

    @property
    def needs_forward(self):
        s = self.settings
        return s["observation"] == "gymnasium" and any(
            s[f"include_{k}_in_observation"] for k in ("cinert", "cvel", "qfrc_actuator",
                                                       "cfrc_ext"))

    def _observation_parts(self):
        """(name, size) of the observation's parts in order: `_base_obs` reads them, and
        `constraint_observation` locates cfrc_ext among them."""
        s, bodies = self.settings, self.mj_model.nbody - 1
        if s["observation"] == "no_xy":
            return (("qpos[2:]", self.nq - 2), ("qvel[2:]", self.nv - 2))
        optional = (("cinert", 10 * bodies), ("cvel", 6 * bodies),
                    ("qfrc_actuator", self.nv - 6), ("cfrc_ext", 6 * bodies))
        return (("qpos[2:]", self.nq - 2), ("qvel", self.nv)) + tuple(
            (name, size) for name, size in optional if s[f"include_{name}_in_observation"])

    def _base_obs(self, qpos, qvel, data):
        read = {"qpos[2:]": lambda: qpos[2:], "qvel[2:]": lambda: qvel[2:], "qvel": lambda: qvel,
                "cinert": lambda: _field(data, "cinert")[1:].ravel(),
                "cvel": lambda: data.cvel[1:].ravel(),
                "qfrc_actuator": lambda: data.qfrc_actuator[6:],
                "cfrc_ext": lambda: _field(data, "cfrc_ext")[1:].ravel()}
        return jnp.concatenate([read[name]() for name, _ in self._observation_parts()])

    def _xy(self, data):
        mass = self.mjx_model.body_mass
        return (mass @ data.xipos / jnp.sum(mass))[:2]

    def _healthy(self, qpos, qvel):
        return _between(qpos[2], *self.settings["healthy_z_range"]).astype(jnp.float32)

    def _terms(self, before, after, action, healthy):
        s = self.settings
        v = (self._xy(after) - self._xy(before)) / self.dt
        contact_forces = self._stale_cfrc_ext(after)
        contact_cost = jnp.clip(s["contact_cost_weight"] * jnp.sum(contact_forces ** 2),
                                *s["contact_cost_range"])
        survive = jnp.ones((), jnp.float32) if s["survive_reward_always"] else healthy
        return dict(reward_forward=s["forward_reward_weight"] * v[0],
                    reward_ctrl=-s["ctrl_cost_weight"] * jnp.sum(action ** 2),
                    reward_contact=-contact_cost,
                    reward_survive=s["healthy_reward"] * survive,
                    reward_fall=-s["fall_penalty"] * (1.0 - healthy),
                    x_position=after.qpos[0], y_position=after.qpos[1],
                    x_velocity=v[0], y_velocity=v[1])
