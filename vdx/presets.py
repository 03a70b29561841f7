"""Settings shared by the experiment files in `experiments/` (one builder per domain).

Each `experiments/<domain>_<learner>.py` is `get_config(arg)` = `variant(<domain>(learner), arg)`,
so the td3 / her / uvd configs of a domain differ only where the learners differ.
"""

from __future__ import annotations

import ml_collections

from vdx.config import base_config


def _learner_defaults(c: ml_collections.ConfigDict, learner: str) -> ml_collections.ConfigDict:
    c.learner = learner  # (its own defaults, e.g. the critic head, live in its module)
    return c


def pointmass(learner: str) -> ml_collections.ConfigDict:
    """A point mass reaching random goals in [-1, 1]^2 (fast CPU check of every learner).

    Exploration sigma 0.5: with the authors' 0.1 the mass barely leaves its start
    (0.01 per step) and UVD and HER stall (measured: tests/test_learning.py notes)."""
    c = _learner_defaults(base_config(), learner)
    c.name = f"pointmass_{learner}"
    c.env_name = "PointMass"
    c.num_envs = 8
    c.updates_per_train_step = 2
    c.num_train_steps = 8_000
    c.replay_size = 100_000
    c.min_replay_size = 1_000
    c.batch_size = 128
    c.actor_burnin = 500
    c.exploration_noise = 0.5
    c.optimizer = "adam"
    c.actor_lr = c.critic_lr = 1e-3
    c.actor_hidden = c.critic_hidden = (64, 64)
    c.uvd.flow_hidden = (64, 64)
    c.uvd.flow_layers = 4
    c.uvd.flow_lr = 1e-3
    c.uvd.density_window = 10_000
    c.uvd.spatial_smoothing = 0.05
    c.uvd.reward_factor = 0.1
    c.eval_every = 1_000
    c.eval_episodes = 100
    return c


def cliffwalk(learner: str, slip: float = 0.25) -> ml_collections.ConfigDict:
    """The Figure 1 cliff walk (6 x 3, slip 0.25, 27 steps; envs/cliffwalk.py): the discounted
    optimum (gamma 0.98) takes the detour (success 0.893), the cliff path succeeds with 0.672.

    Chosen from the sweeps in benchmarks/RESULTS.md ("Cliff walk"): one-hot (tabular) cell
    observations, TD3 target-policy smoothing 0.3 (it smooths the critic across the four action
    sectors, so the deterministic policy gradient can leave a sector), 1000 uniformly random
    exploration steps per env, 2 updates per step of 16 envs, 20 000 train steps, 8 seeds."""
    c = pointmass(learner)
    c.name = f"cliffwalk_{learner}"
    c.env_name = "CliffWalk"
    c.env_kwargs = ml_collections.ConfigDict({"width": 6, "height": 3, "slip": slip,
                                              "episode_length": 27, "observation": "onehot"})
    c.gamma = 0.98
    c.num_envs = 16
    c.num_seeds = 8
    c.target_noise = 0.3
    c.random_action_steps = 1_000
    c.num_train_steps = 20_000
    c.eval_every = 5_000
    return c


# Fetch tasks: env name, flow layers (the authors' num_bijectors), shuffle_goals.
FETCH_TASKS = {
    "push": ("FetchPush", 6, False),
    "slide": ("FetchSlide", 5, True),
    "slide_noise": ("FetchSlide-noise", 5, False),
    "push_small_goal": ("FetchPush-small-goal", 10, False),
}


def fetch(task: str, learner: str) -> ml_collections.ConfigDict:
    """The authors' Fetch settings (reference protocol; their json configs): gamma 0.98, batch 512,
    replay 1.5M, density window 50k, 4-step truncation with uniform offsets, reward factor 0.02,
    RMSprop lr 8e-4 (policy, critic) and 2e-4 (flow, weight decay 1e-5), Polyak 0.01, exploration
    sigma 0.1, no target noise, 10k actor burn-in, 1k warm-up, 400-400 leaky-ReLU networks,
    300-300 coupling conditioners, at most one env step per gradient update, 2M iterations,
    evaluation every 10k iterations on 50 episodes."""
    if task not in FETCH_TASKS:
        raise ValueError(f"fetch task={task!r}; accepted: {', '.join(FETCH_TASKS)}")
    env_name, flow_layers, shuffle_goals = FETCH_TASKS[task]
    c = _learner_defaults(base_config(), learner)
    c.name = f"fetch_{task}_{learner}"
    c.env_name = env_name
    c.uvd.flow_layers = flow_layers
    c.shuffle_goals = shuffle_goals
    c.num_train_steps = 2_000_000
    c.eval_every = 10_000
    c.eval_episodes = 50
    return c
