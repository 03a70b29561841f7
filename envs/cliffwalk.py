"""The cliff walk of Figure 1 (paper section 3.1) as a JAX env, plus an exact numpy solver.

Grid `width` x `height`; cells are (x, y) with y = 0 the bottom row. The agent starts in the
bottom-left cell (0, 0); the default desired goal is the bottom-right cell (width-1, 0); the cliff
is the bottom-row cells between them, x = 1 .. width-2.

Dynamics (independent of the goal, so HER may relabel goals):
- A continuous action a in [-1, 1]^2 picks one of four moves: the axis with the largest |a_i|
  (ties: axis 0, horizontal) and its sign (a_i >= 0: right / up, a_i < 0: left / down).
  Move indices: 0 right (+x), 1 left (-x), 2 up (+y), 3 down (-y).
- With probability `slip` the executed move is replaced by a uniformly random one of the four
  (possibly the intended one): P(executed = m) = (1 - slip) [m = intended] + slip / 4.
- Moving into a wall keeps the agent in place. A cliff cell is absorbing: the agent stays there
  until the episode ends. Nothing terminates (`terminated` stays 0); every episode lasts
  `episode_length` steps. The goal cell is not absorbing in the env (the agent stays on the
  bottom-right goal by pushing into the wall).

achieved_goal = (x / (width-1), y / (height-1)) and obs the same coordinates, or a one-hot of the
cell (`observation="onehot"`, a tabular input); desired_goal = the goal cell in the same
coordinates. Success: the cells coincide; reward -1 / 0.

The solver (numpy, host side) computes exact transition probabilities of the same model:
`transition_matrix`, `success_probability` (first passage within a horizon), `optimal_policy`
(discounted value iteration), `finite_horizon_optimum` (time-dependent optimum, an upper bound on
any policy's success within the horizon), `cliff_path_policy`, `policy_moves_from_actions`,
`all_cell_observations`, `solver_report`.

Defaults (width 6, height 3, slip 0.25, episode_length 27 = 3 x the 9-step detour) were chosen
from `size_table()`: the discounted optimum (gamma 0.98) takes the detour along the top row and
succeeds with probability 0.893 (finite-horizon optimum 0.893), the cliff path along row 1 with
0.672. Note: the detour is 2 steps longer, so with gamma <= 0.9 the discounted optimum is the
cliff path itself; the detour needs gamma >= ~0.95 (0.95: 0.883, 0.98 and above: 0.893).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import Env, State, make_state, register

RIGHT, LEFT, UP, DOWN = 0, 1, 2, 3
MOVE_NAMES = ("right", "left", "up", "down")
# (dx, dy) per move index.
MOVE_DELTAS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], np.int32)
# A canonical continuous action per move (maps back to that move).
MOVE_ACTIONS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], np.float32)


def action_to_move(action: jax.Array) -> jax.Array:
    """Continuous action(s) (..., 2) -> move index (...) int32: the axis of the largest |a_i|
    (ties: axis 0) and its sign (>= 0: right / up)."""
    action = jnp.asarray(action, jnp.float32)
    axis = jnp.argmax(jnp.abs(action), axis=-1).astype(jnp.int32)
    value = jnp.take_along_axis(action, axis[..., None], axis=-1)[..., 0]
    return (2 * axis + (value < 0).astype(jnp.int32)).astype(jnp.int32)


class CliffWalk(Env):
    """The Figure 1 grid world. `data` is the agent cell (x, y) int32."""

    def __init__(self, width: int = 6, height: int = 3, slip: float = 0.25,
                 episode_length: int = 27, goal_mode: str = "fixed",
                 observation: str = "coordinates"):
        if width < 3 or height < 2:
            raise ValueError(f"CliffWalk needs width >= 3 and height >= 2, got {width}x{height}")
        if not 0.0 <= slip <= 1.0:
            raise ValueError(f"slip={slip} must lie in [0, 1]")
        if goal_mode not in ("fixed", "random"):
            raise ValueError(f"goal_mode={goal_mode!r}; accepted: 'fixed', 'random'")
        if observation not in ("coordinates", "onehot"):
            raise ValueError(f"observation={observation!r}; accepted: 'coordinates', 'onehot'")
        self.observation = observation
        self.width, self.height = int(width), int(height)
        self.slip = float(slip)
        self.episode_length = int(episode_length)
        self.goal_mode = goal_mode
        self.start = (0, 0)
        self.default_goal = (self.width - 1, 0)
        self._scale = np.array([self.width - 1, self.height - 1], np.float32)
        cells = [(x, y) for y in range(self.height) for x in range(self.width)]
        # Goals for goal_mode="random": non-cliff cells other than the start (the same
        # distribution as sampling non-cliff cells uniformly and resampling while at the start).
        self._goal_cells = np.array([c for c in cells if not self.is_cliff_cell(*c)
                                     and c != self.start], np.int32)

    # ---- geometry -------------------------------------------------------------------------
    def is_cliff_cell(self, x: int, y: int) -> bool:
        return y == 0 and 0 < x < self.width - 1

    def cell_to_coords(self, cell) -> jax.Array:
        return jnp.asarray(cell, jnp.float32) / jnp.asarray(self._scale)

    def coords_to_cell(self, coords) -> jax.Array:
        return jnp.round(jnp.asarray(coords, jnp.float32) * self._scale).astype(jnp.int32)

    @property
    def action_size(self) -> int:
        return 2

    def observe(self, cell: jax.Array) -> jax.Array:
        """obs of a cell: its coordinates (2-D), or a one-hot of the cell index (width*height-D,
        `observation="onehot"`: a tabular input, as in the paper's grid world)."""
        coords = self.cell_to_coords(cell)
        if self.observation == "coordinates":
            return coords
        index = cell[..., 1] * self.width + cell[..., 0]
        return jax.nn.one_hot(index, self.width * self.height, dtype=jnp.float32)

    def obs_to_coords(self, obs: jax.Array) -> jax.Array:
        if self.observation == "coordinates":
            return obs
        return obs @ jnp.asarray(all_cell_observations_coords(self).reshape(-1, 2))

    # ---- API --------------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> State:
        key, goal_key = jax.random.split(key)
        pos = jnp.asarray(self.start, jnp.int32)
        if self.goal_mode == "fixed":
            goal = jnp.asarray(self.default_goal, jnp.int32)
        else:
            idx = jax.random.randint(goal_key, (), 0, len(self._goal_cells))
            goal = jnp.asarray(self._goal_cells)[idx]
        ag = self.cell_to_coords(pos)
        dg = self.cell_to_coords(goal)
        return make_state(pos, self.observe(pos), ag, dg, key, success=self.is_success(ag, dg))

    def step(self, state: State, action: jax.Array) -> State:
        key, slip_key, move_key = jax.random.split(state.key, 3)
        pos = state.data
        intended = action_to_move(action)
        slipped = jax.random.uniform(slip_key) < self.slip
        random_move = jax.random.randint(move_key, (), 0, 4, dtype=jnp.int32)
        move = jnp.where(slipped, random_move, intended)
        moved = pos + jnp.asarray(MOVE_DELTAS)[move]
        moved = jnp.clip(moved, 0, jnp.asarray([self.width - 1, self.height - 1], jnp.int32))
        in_cliff = (pos[1] == 0) & (pos[0] > 0) & (pos[0] < self.width - 1)
        new_pos = jnp.where(in_cliff, pos, moved).astype(jnp.int32)
        ag = self.cell_to_coords(new_pos)
        step_count = state.step_count + 1
        success = self.is_success(ag, state.desired_goal)
        done = (step_count >= self.episode_length).astype(jnp.float32)
        return make_state(new_pos, self.observe(new_pos), ag, state.desired_goal, key,
                          reward=self.compute_reward(ag, state.desired_goal), done=done,
                          terminated=0.0, success=success, step_count=step_count)

    def is_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        tol = 0.5 / jnp.asarray(self._scale)  # half a cell along each axis
        close = jnp.abs(jnp.asarray(achieved_goal) - jnp.asarray(desired_goal)) < tol
        return jnp.all(close, axis=-1).astype(jnp.float32)

    def density_target(self, goal: jax.Array, obs: jax.Array) -> jax.Array:
        """The goal's displacement from the agent, `goal - coords(obs)` (as the Fetch target)."""
        return goal - self.obs_to_coords(obs)

    def exact_evaluation(self, policy) -> dict:
        """Exact success probability, for the default goal, of the learned deterministic policy
        (`eval_exact_success`: the actor's action at every cell mapped to its move), computed in
        JAX inside the compiled evaluation: P(reach the goal within episode_length steps from the
        start), first passage. The optimum and the cliff path's value come along for reference,
        and `eval_cliff_path_moves` is the fraction of cells of the row above the cliff where the
        policy walks the cliff path."""
        cells = self.width * self.height
        goal = jnp.broadcast_to(self.cell_to_coords(self.default_goal), (cells, 2))
        obs = jnp.asarray(all_cell_observations(self)).reshape(cells, -1)
        moves = action_to_move(policy(obs, goal))
        P = jnp.asarray(_absorbing(transition_matrix(self), _goal_index(self, None)))
        P_pi = P[jnp.arange(cells), moves]  # (cells, cells)
        start = jnp.zeros(cells).at[_index(self, *self.start)].set(1.0)
        dist = jax.lax.fori_loop(0, self.episode_length, lambda _, d: d @ P_pi, start)
        report = _cached_report(self)
        on_cliff_row = moves.reshape(self.height, self.width)[1, :] == report.cliff_moves[1, :]
        return {"eval_exact_success": dist[_goal_index(self, None)],
                "eval_exact_optimum": jnp.float32(report.optimal_success),
                "eval_exact_cliff_path": jnp.float32(report.cliff_path_success),
                "eval_cliff_path_moves": jnp.mean(on_cliff_row.astype(jnp.float32))}

    def render(self, state: State, cell_px: int = 16) -> np.ndarray:
        """RGB uint8 (height*cell_px, width*cell_px, 3): cliff black, start grey, goal green,
        agent a red disc; bottom row of the grid at the bottom of the image."""
        w, h, c = self.width, self.height, cell_px
        img = np.full((h * c, w * c, 3), 235, np.uint8)
        row = lambda y: h - 1 - y  # image row of grid row y

        def fill(x, y, colour, margin=0):
            r = row(y)
            img[r * c + margin:(r + 1) * c - margin, x * c + margin:(x + 1) * c - margin] = colour

        for x in range(w):
            if self.is_cliff_cell(x, 0):
                fill(x, 0, (0, 0, 0))
        fill(*self.start, (170, 170, 170))
        gx, gy = np.asarray(self.coords_to_cell(state.desired_goal)).tolist()
        fill(gx, gy, (60, 180, 75))
        img[::c, :] = 200  # grid lines
        img[:, ::c] = 200
        ax, ay = np.asarray(state.data).tolist()
        yy, xx = np.mgrid[0:c, 0:c]
        disc = (yy - (c - 1) / 2) ** 2 + (xx - (c - 1) / 2) ** 2 <= (0.35 * c) ** 2
        patch = img[row(ay) * c:(row(ay) + 1) * c, ax * c:(ax + 1) * c]
        patch[disc] = (220, 40, 40)
        return img


register("CliffWalk", CliffWalk)


# ---- exact solver (numpy, host) -----------------------------------------------------------

def _index(env: CliffWalk, x: int, y: int) -> int:
    return y * env.width + x


def _goal_index(env: CliffWalk, goal) -> int:
    gx, gy = env.default_goal if goal is None else (int(goal[0]), int(goal[1]))
    if not (0 <= gx < env.width and 0 <= gy < env.height):
        raise ValueError(f"goal cell {(gx, gy)} is outside the {env.width}x{env.height} grid")
    return _index(env, gx, gy)


def transition_matrix(env: CliffWalk) -> np.ndarray:
    """P[s, move, s'] (float64), s = y * width + x: the env's exact dynamics (slip, walls,
    absorbing cliff)."""
    n = env.width * env.height
    P = np.zeros((n, 4, n))
    for y in range(env.height):
        for x in range(env.width):
            s = _index(env, x, y)
            if env.is_cliff_cell(x, y):
                P[s, :, s] = 1.0
                continue
            for m in range(4):
                for e in range(4):
                    p = (1.0 - env.slip) * (e == m) + env.slip / 4.0
                    nx = min(max(x + MOVE_DELTAS[e, 0], 0), env.width - 1)
                    ny = min(max(y + MOVE_DELTAS[e, 1], 0), env.height - 1)
                    P[s, m, _index(env, nx, ny)] += p
    return P


def _absorbing(P: np.ndarray, g: int) -> np.ndarray:
    P = P.copy()
    P[g] = 0.0
    P[g, :, g] = 1.0
    return P


def success_probability(env: CliffWalk, policy_moves: np.ndarray, goal=None,
                        horizon: int | None = None) -> float:
    """Exact probability that the stationary deterministic policy `policy_moves` (height, width)
    int in 0..3, indexed [y, x], reaches `goal` (cell (x, y); default bottom-right) at some step
    within `horizon` (default env.episode_length) steps from the start (first passage)."""
    moves = np.asarray(policy_moves).reshape(-1).astype(int)
    if moves.shape[0] != env.width * env.height or moves.min() < 0 or moves.max() > 3:
        raise ValueError(f"policy_moves must be ({env.height}, {env.width}) ints in 0..3")
    horizon = env.episode_length if horizon is None else int(horizon)
    g = _goal_index(env, goal)
    P = _absorbing(transition_matrix(env), g)
    Ppi = P[np.arange(len(moves)), moves]  # (S, S)
    p = np.zeros(len(moves))
    p[g] = 1.0
    for _ in range(horizon):
        p = Ppi @ p  # goal row keeps p[g] = 1
    return float(p[_index(env, *env.start)])


def finite_horizon_optimum(env: CliffWalk, goal=None, horizon: int | None = None):
    """The optimal time-dependent policy for reaching `goal` within `horizon` steps: returns
    (success, moves (horizon, height, width)) with moves[t] the move with t steps elapsed. Its
    success bounds that of every policy (stationary or not) from above."""
    horizon = env.episode_length if horizon is None else int(horizon)
    g = _goal_index(env, goal)
    P = _absorbing(transition_matrix(env), g)
    p = np.zeros(P.shape[0])
    p[g] = 1.0
    moves = np.zeros((horizon, env.height, env.width), np.int32)
    for t in reversed(range(horizon)):  # p = success within horizon - t steps
        q = P @ p  # (S, 4)
        moves[t] = q.argmax(-1).reshape(env.height, env.width)
        p = q.max(-1)
        p[g] = 1.0
    return float(p[_index(env, *env.start)]), moves


def optimal_policy(env: CliffWalk, gamma: float = 0.98, goal=None, tol: float = 1e-12):
    """Discounted value iteration for reaching `goal` (absorbing in the computation; value
    E[gamma^(T-1)] of the first hitting time T). Returns (moves (height, width) int32, success)
    with `success` = success_probability of that stationary greedy policy within
    env.episode_length steps. Ties go to the lowest move index."""
    g = _goal_index(env, goal)
    P = _absorbing(transition_matrix(env), g)
    is_goal = np.zeros(P.shape[0])
    is_goal[g] = 1.0
    v = np.zeros(P.shape[0])
    for _ in range(100_000):
        q = P @ (is_goal + gamma * (1.0 - is_goal) * v)  # (S, 4)
        new_v = q.max(-1)
        if np.max(np.abs(new_v - v)) < tol:
            v = new_v
            break
        v = new_v
    q = P @ (is_goal + gamma * (1.0 - is_goal) * v)
    # Round before argmax so moves equal up to float noise tie deterministically.
    moves = np.round(q, 12).argmax(-1).reshape(env.height, env.width).astype(np.int32)
    return moves, success_probability(env, moves, goal)


def cliff_path_policy(env: CliffWalk):
    """The short risky path: up from the start, right along row 1 (directly above the cliff),
    down into the goal; cells above row 1 step down to it, the bottom-right cell pushes right
    (stays). Returns (moves (height, width) int32, success within env.episode_length)."""
    moves = np.full((env.height, env.width), DOWN, np.int32)
    moves[0, :] = UP
    moves[1, :] = RIGHT
    moves[1, env.width - 1] = DOWN
    moves[0, env.width - 1] = RIGHT
    return moves, success_probability(env, moves)


def all_cell_observations_coords(env: CliffWalk) -> np.ndarray:
    """Coordinates (height, width, 2) float32 of every cell, indexed [y, x]."""
    ys, xs = np.mgrid[0:env.height, 0:env.width]
    cells = np.stack([xs, ys], -1).astype(np.float32)
    return cells / env._scale


def all_cell_observations(env: CliffWalk) -> np.ndarray:
    """Observations (height, width, obs_size) float32 of every cell, indexed [y, x]."""
    if env.observation == "coordinates":
        return all_cell_observations_coords(env)
    return np.eye(env.width * env.height, dtype=np.float32).reshape(env.height, env.width, -1)


def policy_moves_from_actions(env: CliffWalk, actions) -> np.ndarray:
    """Continuous actions (height, width, 2) (an actor evaluated on all_cell_observations) ->
    move table (height, width) int32 with the env's own mapping."""
    actions = np.asarray(actions, np.float32)
    if actions.shape != (env.height, env.width, 2):
        raise ValueError(f"actions must be ({env.height}, {env.width}, 2), got {actions.shape}")
    return np.asarray(action_to_move(actions), np.int32)


def render_policy(moves: np.ndarray) -> str:
    """A text picture of a move table, top row first."""
    arrows = np.array([">", "<", "^", "v"])
    return "\n".join("".join(arrows[np.asarray(moves)[y]]) for y in reversed(range(len(moves))))


_REPORTS: dict = {}


def _cached_report(env: CliffWalk, gamma: float = 0.98) -> "SolverReport":
    key = (env.width, env.height, env.slip, env.episode_length, gamma)
    if key not in _REPORTS:
        _REPORTS[key] = solver_report(env, gamma)
    return _REPORTS[key]


class SolverReport(NamedTuple):
    optimal_success: float  # stationary greedy policy of discounted value iteration
    finite_horizon_success: float  # time-dependent optimum within the episode (upper bound)
    cliff_path_success: float
    optimal_moves: np.ndarray
    cliff_moves: np.ndarray


def solver_report(env: CliffWalk, gamma: float = 0.98) -> SolverReport:
    moves, success = optimal_policy(env, gamma)
    fh, _ = finite_horizon_optimum(env)
    cliff_moves, cliff = cliff_path_policy(env)
    return SolverReport(success, fh, cliff, moves, cliff_moves)


def size_table(sizes=((5, 3), (6, 3), (7, 3), (5, 4), (6, 4)), slips=(0.2, 0.25, 0.3),
               horizon_factor: float = 3.0, gamma: float = 0.98):
    """{(width, height, slip, horizon): (optimal, finite-horizon optimum, cliff path)} with
    horizon = horizon_factor x the detour length along the top row (width + 2 height - 3)."""
    table = {}
    for w, h in sizes:
        for slip in slips:
            horizon = int(round(horizon_factor * (w + 2 * h - 3)))
            r = solver_report(CliffWalk(w, h, slip, horizon), gamma)
            table[(w, h, slip, horizon)] = (r.optimal_success, r.finite_horizon_success,
                                            r.cliff_path_success)
    return table


if __name__ == "__main__":
    for k, v in size_table().items():
        print(k, "optimal %.3f  finite-horizon %.3f  cliff %.3f  margin %.3f"
              % (v[0], v[1], v[2], v[0] - v[2]))
    r = solver_report(CliffWalk())
    print(render_policy(r.optimal_moves))
