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
    # the imitation learners' demonstrations on this domain (a scripted path; unused by others)
    c.demos.path = POINTMASS_DEMOS
    c.demos.trajectories, c.demos.every, c.demos.offset = (0,), 2, 0
    return c


# The small imitation task (vdi / bc): a goal-less point mass starting at (-0.8, 0) and a
# scripted demonstration (demos/record_scripted.py) that goes right at full speed along y = 0
# into the wall at x = 1 (18 steps) and presses on there; no reward.
POINTMASS_DEMOS = "demos/pointmass_path.npz"
POINTMASS_PATH_ENV = {"goals": False, "start": (-0.8, 0.0), "start_noise": 0.02,
                      "episode_length": 30}


def pointmass_imitation(learner: str) -> ml_collections.ConfigDict:
    """Imitate the demonstrated point-mass path (CPU, a minute or two): `vdi` from every second
    demonstrated state (15 states, no actions), `bc` from all 30 state-action pairs.

    VDI at small scale: gamma 0.98 (offsets with ratio gamma^2), Adam (actor 1e-4, critic and
    flows 1e-3), 64-64 networks, 4 coupling layers of 64-64, spatial smoothing 0.1 (normalised
    units), density factor 2, the frozen flows and demo weights refreshed every 500 updates,
    critic from update 500, actor from 1000, exploration sigma 0.5 (measured on CPU, 3 seeds x
    2000 train steps: 2 of 3 seeds trace the path to within 0.02, the third saturates
    diagonally into a wall; actor lr 1e-3 or sigma 0.3 saturate more often)."""
    c = pointmass(learner)
    c.name = f"pointmass_{learner}"
    c.env_kwargs = ml_collections.ConfigDict(dict(POINTMASS_PATH_ENV))
    c.demos.every = 1  # all 30 pairs (experiments/pointmass_vdi.py: every second state)
    c.gamma = 0.98
    c.num_envs = 8
    c.updates_per_train_step = 2
    c.num_train_steps = 2_000
    c.replay_size = 50_000
    c.min_replay_size = 1_000
    c.batch_size = 128
    c.exploration_noise = 0.5
    c.actor_burnin = 1_000
    c.tau = 0.01
    c.optimizer = "adam"
    c.actor_lr, c.critic_lr = 1e-4, 1e-3
    c.vdi.density_factor = 2.0
    c.actor_hidden = c.critic_hidden = (64, 64)
    c.vdi.flow_lr = 1e-3
    c.vdi.flow_hidden = (64, 64)
    c.vdi.flow_layers = 4
    c.vdi.density_window = 10_000
    c.vdi.density_burnin = 500
    c.vdi.target_period = c.vdi.target_period_early = 500
    c.eval_every = 500
    c.eval_episodes = 10
    return c


# VDI on the non-exploitable MJX locomotion envs: env, shipped demonstrations, selection
# (vdx.demofile.AUTHORS_*), and the settings where HalfCheetah and Humanoid differ (spec section 5).
LOCOMOTION_VDI = {
    "halfcheetah": dict(
        env_name="HalfCheetah-NonExploitable", demos="demos/halfcheetah_nonexploitable.npz",
        variant="states", critic_lr=3e-4, flow_lr=1e-5, flow_weight_decay=1e-5,
        temporal_smoothing=0.0, exploration_noise=0.3, exploration_decay_updates=250_000,
        actor_burnin=9_000, density_burnin=8_000, target_period=8_000, target_early_updates=0,
        critic_output_bias=-1.0, updates=1_000_000,
        # not the authors' (0): with 0 the policy saturates every action at +-1 and stands still
        # on 3 of 3 GPU seeds and 1 of 1 CPU seed; with 1e-3 it walks (0.53-0.63 of the
        # demonstrations' return at 120k updates, 3 of 3; benchmarks/RESULTS.md, "First GPU runs")
        actor_preactivation_l2=1e-3,
        # ... and from update 250k (the exploration drop) on only beyond |x| = 3: the plain
        # penalty held 3 of 3 seeds at 0.71-0.78 to 540k; with the margin 3 of 3 gained
        # 0.17-0.20 from 240k to 480k, to 0.79, 0.77, 0.87, beside 0.01-0.03 for the plain one
        # (RESULTS.md, "The margin from 250k"); from the start it lets a seed slide to +-1
        actor_preactivation_margin=3.0, actor_preactivation_margin_from=250_000),
    "humanoid": dict(
        env_name="Humanoid-NonExploitable", demos="demos/humanoid_nonexploitable.npz",
        variant="states+previous_action", critic_lr=1e-4, flow_lr=2e-5,
        flow_weight_decay=1e-6, temporal_smoothing=0.98, exploration_noise=0.1,
        exploration_decay_updates=0, actor_burnin=8_000, density_burnin=5_000,
        target_period=50_000, target_early_updates=50_000, critic_output_bias=0.0,
        updates=2_500_000, actor_preactivation_l2=0.0,  # the authors'; unmeasured with a penalty
        actor_preactivation_margin=0.0, actor_preactivation_margin_from=0),
}


def locomotion_vdi(task: str) -> ml_collections.ConfigDict:
    """VDI with the authors' code settings (../shared/docs/vdi-spec.md sections 4-5): one
    demonstrated trajectory, every 20th state from step 10 (50 states; Humanoid: (s_{t+1}, a_t)
    through the env's previous-action observation), gamma 0.995, batch 256, replay 1.5M, flow
    window 500k, 4-step offsets with ratio gamma^N, torch's RMSprop (eps outside the square
    root), policy lr 3e-4, Polyak 0.005, no target noise, 400-300 policy and 400-400 critics
    (leaky ReLU, torch.nn.Linear's initial weights in every layer but the critics' last,
    output / 10), 5 coupling layers of 400-400, spatial smoothing 0.1, density factor 4, 10 env
    steps per update (100 envs step once per train step of 10 updates), evaluation every 20k
    updates; HalfCheetah: critic lr 3e-4, flow lr 1e-5 (L2 1e-5), exploration 0.3 then 0.1
    from update 250k, burn-in 9000 / 8000, refresh every 8000, 1M updates, and, not the
    authors', vdi.actor_preactivation_l2 1e-3, from update 250k on beyond |x| = 3 only
    (vdi.actor_preactivation_margin); Humanoid: critic lr 1e-4, flow lr 2e-5 (L2
    1e-6), temporal smoothing 0.98, exploration 0.1, burn-in 8000 / 5000, refresh every 5000
    until 50k then every 50k, critic bias 0, 2.5M updates."""
    if task not in LOCOMOTION_VDI:
        raise ValueError(f"locomotion task={task!r}; accepted: {', '.join(LOCOMOTION_VDI)}")
    t = LOCOMOTION_VDI[task]
    c = _learner_defaults(base_config(), "vdi")
    c.name = f"{task}_vdi"
    c.env_name = t["env_name"]
    c.demos.path = t["demos"]
    c.demos.trajectories, c.demos.every, c.demos.offset = (0,), 20, 10
    c.demos.variant = t["variant"]
    c.gamma = 0.995
    c.batch_size = 256
    c.replay_size = 1_500_000
    c.min_replay_size = 1_000
    c.num_envs = 100
    c.env_steps_per_train_step = 1
    c.updates_per_train_step = 10
    c.num_train_steps = t["updates"] // c.updates_per_train_step
    c.optimizer = "rmsprop_torch"  # torch.optim.RMSprop (vdi.py:173-182)
    c.network_init = "torch"  # torch.nn.Linear's default (vdi_cheetah.py:57-86)
    c.actor_output_init = "network_init"  # no small last layer (vdi_humanoid.py:24-26)
    c.actor_lr = 3e-4
    c.critic_lr = t["critic_lr"]
    c.tau = 0.005
    c.target_noise = 0.0
    c.scale_actions = False  # tanh output passed as is, as the demonstrations' actions (spec 1)
    c.exploration_noise = t["exploration_noise"]
    c.explore_with_target_policy = True
    c.actor_burnin = t["actor_burnin"]
    c.actor_hidden = (400, 300)
    c.critic_hidden = (400, 400)
    c.activation = "leaky_relu"
    v = c.vdi
    v.flow_lr, v.flow_weight_decay = t["flow_lr"], t["flow_weight_decay"]
    v.flow_layers, v.flow_hidden = 5, (400, 400)
    v.density_window = 500_000
    v.sequence_length = 4
    v.spatial_smoothing = 0.1
    v.temporal_smoothing = t["temporal_smoothing"]
    v.density_factor = 4.0
    v.density_burnin = t["density_burnin"]
    v.target_period = t["target_period"]
    v.target_period_early = 5_000
    v.target_early_updates = t["target_early_updates"]
    v.critic_output_bias = t["critic_output_bias"]
    v.exploration_decay_updates = t["exploration_decay_updates"]
    v.exploration_decay_noise = 0.1
    v.actor_preactivation_l2 = t["actor_preactivation_l2"]
    v.actor_preactivation_margin = t["actor_preactivation_margin"]
    v.actor_preactivation_margin_from = t["actor_preactivation_margin_from"]
    v.normalization_rollouts = 10
    c.eval_every = 2_000  # train steps: 20k updates
    c.eval_episodes = 10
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


# Fetch tasks: env name, flow layers (the authors' num_bijectors), uvd.shuffle_goals, learning
# rate of UVD's actor and critic, uvd.reward_factor, observation normaliser. The authors' json
# keys win over their config functions' defaults (../shared/docs/authors-protocol-audit.md): the
# small-goal json has no learning rates (fetch_{td3,her,uvd}.py default 2e-4), the Slide jsons
# no reward_factor (fetch_uvd.py default 0.1); FetchSlide-v1 gets their SlideNormalizer
# (fetch.py:72-73) with and without action noise. TD3 and HER take FETCH_TD3_LR on every task.
FETCH_TASKS = {
    "push": ("FetchPush", 6, False, 8e-4, 0.02, ""),
    "slide": ("FetchSlide", 5, True, 8e-4, 0.1, "fetch_slide"),
    "slide_noise": ("FetchSlide-noise", 5, False, 8e-4, 0.1, "fetch_slide"),
    "push_small_goal": ("FetchPush-small-goal", 10, False, 2e-4, 0.02, ""),
}
# The paper's Table 1 rate of TD3 and TD3+HER (Sec. A: they "do not always converge to a good
# solution at higher learning rates"), not the jsons' 8e-4: at 8e-4, 3 of 8 FetchPush HER seeds
# over-estimated (Q mean +16, actions at the bounds, success 0 at 400k env steps), at 2e-4 all 8
# learned (0.94-0.98 at 544k; issue 23, benchmarks/RESULTS.md "The paper's learning rate")
FETCH_TD3_LR = 2e-4


def fetch(task: str, learner: str) -> ml_collections.ConfigDict:
    """The authors' Fetch settings (their code: json configs, config functions and agents; the
    corrections of issue 16, sources in docs/design.md "Deviations from the authors' code"): gamma
    0.98, batch 512, replay 1.5M, density window 50k, 4-step truncation with uniform offsets,
    torch's RMSprop (eps outside the square root) with lr 8e-4 for UVD's policy and critic (2e-4 on
    small-goal Push), 2e-4 for TD3's and HER's (the paper's Table 1; the code's 8e-4:
    --config.actor_lr=8e-4 --config.critic_lr=8e-4) and 2e-4 (flow, weight decay 1e-5), reward
    factor 0.02 (0.1 on Slide and Slide+noise), an actor step every update after a 10k-update
    burn-in and the Polyak steps (tau 0.01) of the target actor and critics every second update,
    exploration sigma 0.1 around the target actor, no target noise, 1k warm-up, torch's init of the
    actor's and critics' layers (the actor's last N(0, 0.01)), 400-400 leaky-ReLU actor, 500-500
    critics (the code; the paper's Table 1 says 400-400: --config.critic_hidden='(400, 400)'),
    300-300 coupling conditioners, HER relabelling p = 0.75 (1 - 1/her_k) with the authors' reward
    (`her.reward=future_achieved`; standard HER: `recomputed`), goal shuffling for UVD on Slide, the
    Slide observation normaliser, evaluation of the target actor mu' (their behaviour policy's mean)
    on 50 episodes every 10k iterations, 2M iterations, at most one env step per gradient update."""
    if task not in FETCH_TASKS:
        raise ValueError(f"fetch task={task!r}; accepted: {', '.join(FETCH_TASKS)}")
    env_name, flow_layers, shuffle_goals, lr, reward_factor, normalizer = FETCH_TASKS[task]
    c = _learner_defaults(base_config(), learner)
    c.name = f"fetch_{task}_{learner}"
    c.env_name = env_name
    c.uvd.flow_layers = flow_layers
    c.uvd.shuffle_goals = shuffle_goals  # (ignored by td3 and her, as in the authors' code)
    c.actor_lr = c.critic_lr = FETCH_TD3_LR if learner in ("td3", "her") else lr
    c.uvd.reward_factor = reward_factor
    c.observation_normalizer = normalizer
    c.optimizer = "rmsprop_torch"
    # torch.nn.Linear's default init, as the authors' QNetwork and PolicyNetwork (fetch_her.py,
    # fetch.py; the actor's last layer stays N(0, 0.01)). With flax's, the first torch-RMSprop
    # step (10 lr on every weight) throws the 50 tanh head to Q = -50, past float32 tanh's range,
    # on 7 of 8 seeds (issue 23; docs/design.md, "The authors' Figure 2 protocol")
    c.network_init = "torch"
    c.policy_delay, c.target_delay = 1, 2
    c.critic_hidden = (500, 500)
    c.her.relabel_probability = 1.0 - 1.0 / 4  # her_k = 4
    c.her.reward = "future_achieved"
    c.eval_policy = "target"
    c.num_train_steps = 2_000_000
    c.eval_every = 10_000
    c.eval_episodes = 50
    return c


def locomotion_expert(env_name: str) -> ml_collections.ConfigDict:
    """TD3 experts on the standard-reward MJX locomotion envs (the paper's HalfCheetah expert was
    TD3-trained). Fujimoto et al.'s TD3 settings: 256-256 ReLU networks, Adam 3e-4, batch 256,
    gamma 0.99, Polyak 0.005, target-policy smoothing 0.2 clipped at 0.5, actor delay 2,
    exploration sigma 0.1 around the online actor, 25k uniformly random steps first; a linear
    critic head (returns are in the thousands). For GPU throughput 64 envs step together and
    each train step makes 64 updates (one update per env step, as in the original)."""
    c = _learner_defaults(base_config(), "td3")
    c.name = f"{env_name.lower().replace('-', '_')}_expert"
    c.env_name = env_name
    c.num_envs = 64
    c.env_steps_per_train_step = 1
    c.updates_per_train_step = 64
    c.num_train_steps = 50_000  # 3.2M env steps and updates; stop earlier when good enough
    c.replay_size = 1_000_000
    c.min_replay_size = 25_600
    c.random_action_steps = 400  # per env: 25.6k uniformly random steps in all
    c.batch_size = 256
    c.gamma = 0.99
    c.tau = 0.005
    c.policy_delay = 2
    c.target_noise = 0.2
    c.target_noise_clip = 0.5
    c.actor_burnin = 0
    c.exploration_noise = 0.1
    c.explore_with_target_policy = False
    c.optimizer = "adam"
    c.actor_lr = c.critic_lr = 3e-4
    c.actor_hidden = c.critic_hidden = (256, 256)
    c.activation = "relu"
    c.critic_output = "linear"
    c.eval_every = 500  # 32k env steps
    c.eval_episodes = 8
    c.matmul_precision = "default"  # no exp(log F) targets here: TF32 is safe and faster
    return c


# ================================================================================ GAIL
def gail_settings(c: ml_collections.ConfigDict, num_envs: int, rollout_steps: int,
                  minibatch: int) -> ml_collections.ConfigDict:
    """The on-policy data path of learner gail: every train step is one rollout of
    `rollout_steps` steps of `num_envs` envs and one GAIL iteration over it (PPO minibatches of
    `minibatch`); the replay buffer is the smallest the trainer accepts (two episodes per env)."""
    c.learner = "gail"
    c.num_envs = num_envs
    c.env_steps_per_train_step = rollout_steps
    c.updates_per_train_step = 1
    c.batch_size = minibatch
    c.min_replay_size = num_envs * rollout_steps
    c.random_action_steps = 0
    c.actor_burnin = 0
    c.optimizer = "adam"
    return c


def gail_smoke(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """After `config.smoke`: a rollout of 4 envs x 16 steps in minibatches of 32, 2 epochs, 10
    iterations, evaluated before and after (the MJX evaluation episodes dominate a CPU smoke)."""
    c = gail_settings(c, num_envs=4, rollout_steps=16, minibatch=32)
    c.gail.epochs = 2
    c.gail.discriminator_hidden = (32, 32)
    c.num_train_steps = 10
    c.eval_every = 10
    return c


def pointmass_gail() -> ml_collections.ConfigDict:
    """GAIL on the point-mass path imitation (CPU, about a minute): the discriminator on the 15
    demonstrated states of experiments/pointmass_vdi.py (every second one, no actions), 16 envs
    x 30 steps (one episode each) per iteration, minibatches of 120, 10 epochs, Adam 1e-3,
    64-64 tanh policy and value, log std -0.5, gamma 0.98, lambda 0.95, discriminator 64-64
    Adam 1e-3 with 5 steps per iteration on 240 rows, reward -log(1 - D)."""
    c = pointmass_imitation("gail")
    c.name = "pointmass_gail"
    c.demos.every = 2
    c = gail_settings(c, num_envs=16, rollout_steps=30, minibatch=120)
    c.num_train_steps = 150
    c.replay_size = 16 * 60
    c.actor_lr = 1e-3
    c.actor_hidden = c.critic_hidden = (64, 64)
    c.activation = "tanh"
    g = c.gail
    g.gae_lambda = 0.95
    g.init_log_std = -0.5
    g.discriminator_hidden = (64, 64)
    g.discriminator_lr = 1e-3
    g.discriminator_steps = 5
    g.discriminator_batch = 240
    c.eval_every = 50
    c.eval_episodes = 10
    return c


def locomotion_bc(task: str) -> ml_collections.ConfigDict:
    """Behaviour cloning from the VDI configs' single demonstration (issue 25: the floor every
    imitation method must beat): the same env, file and trajectory, its 50 states every 20th
    from step 10 with their actions (s_t, a_t), the VDI policy network (400-300 leaky ReLU).
    The paper states no BC settings (spec section 6): Adam 1e-3, batch 256 drawn from the 50
    pairs, 20k updates (a 400-300 network fits 50 pairs long before). The 100 envs only run
    the evaluation's policy for the visited-state diagnostic; the replay is small (200k)."""
    c = locomotion_vdi(task)
    c = _learner_defaults(c, "bc")
    c.name = f"{task}_bc"
    c.demos.variant = "states"  # pairs (s_t, a_t)
    c.optimizer = "adam"
    c.actor_lr = 1e-3
    c.num_train_steps = 2_000  # x 10 updates
    c.replay_size = 200_000
    c.eval_every = 200  # train steps: 2k updates
    return c


# GAIL on the non-exploitable locomotion envs: the same env, demonstrations and selection as
# LOCOMOTION_VDI; HalfCheetah's discriminator on (s, a) pairs as the authors' baselines GAIL,
# Humanoid's on (s_{t+1}, a_t) through the previous-action observation (pairs of a
# states+previous_action selection are not defined).
LOCOMOTION_GAIL = {
    "halfcheetah": dict(discriminator_input="state_action", num_train_steps=3_000),
    "humanoid": dict(discriminator_input="state", num_train_steps=6_000),
}


def locomotion_gail(task: str) -> ml_collections.ConfigDict:
    """GAIL with PPO in place of the authors' TRPO (OpenAI baselines run_mujoco defaults, spec
    section 6: 16 workers x 1024 steps per iteration, gamma 0.995, lambda 0.97, policy 2 x 100
    tanh, adversary 100-100 with entropy bonus 1e-3 and one Adam step of 3e-4 per iteration,
    policy entropy 0): 256 envs x 64 steps = 16 384 steps per iteration (baselines' batch),
    gamma 0.995, lambda 0.97, policy and value 2 x 100 tanh (log std 0 as baselines), PPO clip
    0.2, 10 epochs of minibatches of 2048 (80 Adam steps of 3e-4, gradient norm 0.5) instead of
    TRPO's KL-0.01 step with 5 value iterations, adversary 100-100 tanh, Adam 3e-4, entropy
    1e-3, 4 steps per iteration on 4096 rows each (baselines: 1 full-batch step; more steps
    keep D up with 10 PPO epochs), reward -log(1 - D). HalfCheetah 3000 iterations (49M env
    steps), Humanoid 6000 (98M); the authors' baselines runs took >= 75M / 150M."""
    if task not in LOCOMOTION_GAIL:
        raise ValueError(f"locomotion task={task!r}; accepted: {', '.join(LOCOMOTION_GAIL)}")
    t = LOCOMOTION_GAIL[task]
    c = locomotion_vdi(task)  # env, demonstrations, selection, state normalisation, evaluation
    c.name = f"{task}_gail"
    c = gail_settings(c, num_envs=256, rollout_steps=64, minibatch=2048)
    c.replay_size = 256 * 2 * 1000  # the smallest buffer of 1000-step episodes (unused by gail)
    c.num_train_steps = t["num_train_steps"]
    c.actor_lr = 3e-4
    c.actor_hidden = c.critic_hidden = (100, 100)
    c.activation = "tanh"
    c.exploration_noise = 0.3  # only the state-range rollouts of vdi.normalization_rollouts
    g = c.gail
    g.discriminator_input = t["discriminator_input"]
    g.gae_lambda = 0.97
    g.epochs = 10
    g.discriminator_hidden = (100, 100)
    g.discriminator_lr = 3e-4
    g.discriminator_steps = 4
    g.discriminator_batch = 4096
    g.discriminator_entropy = 1e-3
    c.eval_every = 100  # iterations: 1.6M env steps
    c.eval_episodes = 10
    c.matmul_precision = "default"  # no exp(log F) here
    return c
