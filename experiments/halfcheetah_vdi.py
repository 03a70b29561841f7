"""VDI on HalfCheetah-NonExploitable from one demonstrated trajectory subsampled to 50 states, no
actions, no reward (the authors' settings but one, vdi.actor_preactivation_l2 1e-3, without
which the policy saturates, from update 250k on beyond |x| = 3 only, which lets its actions grow:
vdx/presets.py:locomotion_vdi; spec: ../shared/docs/vdi-spec.md).
Needs demos/halfcheetah_nonexploitable.npz, a TD3 expert's recording (`python -m vdx.demos
record --expert RUN_DIR --episodes 20 --out demos/halfcheetah_nonexploitable.npz`); the smoke
variant uses a scripted 200-step recording (demos/record_scripted.py), not an expert.

python -m vdx.run --config experiments/halfcheetah_vdi.py[:smoke] [--config.num_seeds=3]
The paper's values instead of the code's: --config.optimizer=adam --config.vdi.critic_loss=squared
--config.vdi.flow_lr=1e-4 --config.vdi.exploration_decay_updates=25000; the authors' code exactly:
--config.vdi.actor_preactivation_l2=0 --config.vdi.actor_preactivation_margin=0; the preset before
2026-12-25: --config.vdi.actor_preactivation_margin=0
"""
from vdx.config import variant
from vdx.presets import locomotion_vdi

SMOKE_DEMOS = "demos/halfcheetah_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_vdi("halfcheetah"), arg)
    if arg == "smoke":
        c.demos.path = SMOKE_DEMOS
        c.demos.every = 20
    return c
