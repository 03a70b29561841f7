"""GAIL (PPO + a state discriminator) on Humanoid-NonExploitable (43-D observation + the previous
action) from one demonstrated trajectory: 50 pairs (s_{t+1}, a_t) as VDI's, no reward
(settings: vdx/presets.py:locomotion_gail; the authors' baselines GAIL defaults:
../shared/docs/vdi-spec.md section 6). Needs demos/humanoid_nonexploitable.npz (see
experiments/humanoid_vdi.py); the smoke variant uses a scripted 200-step recording.

python -m vdx.run --config experiments/humanoid_gail.py[:smoke] [--config.num_seeds=3]
"""
from vdx.config import variant
from vdx.presets import gail_smoke, locomotion_gail

SMOKE_DEMOS = "demos/humanoid_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_gail("humanoid"), arg)
    if arg == "smoke":
        c = gail_smoke(c)
        c.demos.path = SMOKE_DEMOS
    return c
