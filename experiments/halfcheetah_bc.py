"""Behaviour cloning on HalfCheetah-NonExploitable from one demonstrated trajectory's 50 state-action
pairs (every 20th from step 10; settings: vdx/presets.py:locomotion_bc), the floor VDI must beat.
Needs demos/halfcheetah_nonexploitable.npz (see experiments/halfcheetah_vdi.py); the smoke variant uses
the scripted 200-step recording.

python -m vdx.run --config experiments/halfcheetah_bc.py[:smoke] [--config.num_seeds=3]
"""
from vdx.config import variant
from vdx.presets import locomotion_bc

SMOKE_DEMOS = "demos/halfcheetah_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_bc("halfcheetah"), arg)
    if arg == "smoke":
        c.demos.path = SMOKE_DEMOS
    return c
