"""GAIL (PPO + a state-action discriminator) on HalfCheetah-NonExploitable from one demonstrated
trajectory subsampled to 50 state-action pairs, no reward: Figure 3's baseline in the same
harness as VDI (settings: vdx/presets.py:locomotion_gail; the authors' baselines GAIL defaults:
../shared/docs/vdi-spec.md section 6). Needs demos/halfcheetah_nonexploitable.npz (see
experiments/halfcheetah_vdi.py); the smoke variant uses the scripted 200-step recording.

python -m vdx.run --config experiments/halfcheetah_gail.py[:smoke] [--config.num_seeds=3]
More demonstrations: --config.demos.trajectories='(0,1,2,3)' (4 x 50), --config.demos.every=1
(1 x 1000); see benchmarks/reproduce_fig3.sh.
"""
from vdx.config import variant
from vdx.presets import gail_smoke, locomotion_gail

SMOKE_DEMOS = "demos/halfcheetah_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_gail("halfcheetah"), arg)
    if arg == "smoke":
        c = gail_smoke(c)
        c.demos.path = SMOKE_DEMOS
        c.demos.every = 20
    return c
