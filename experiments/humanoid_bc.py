"""Behaviour cloning on Humanoid-NonExploitable from one demonstrated trajectory's 50 state-action
pairs (every 20th from step 10; settings: vdx/presets.py:locomotion_bc), the floor VDI must beat.
Needs demos/humanoid_nonexploitable.npz (see experiments/humanoid_vdi.py); the smoke variant uses
the scripted 200-step recording.

python -m vdx.run --config experiments/humanoid_bc.py[:smoke] [--config.num_seeds=3]
"""
from vdx.config import variant
from vdx.presets import locomotion_bc

SMOKE_DEMOS = "demos/humanoid_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_bc("humanoid"), arg)
    if arg == "smoke":
        c.demos.path = SMOKE_DEMOS
    return c
