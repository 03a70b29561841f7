"""TD3 expert for Humanoid (standard reward; settings: vdx/presets.py:locomotion_expert), the
source of the demonstrations VDI imitates (python -m vdx.demos record --expert RUN_DIR ...).

python -m vdx.run --config experiments/humanoid_expert.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import locomotion_expert


def get_config(arg=None):
    return variant(locomotion_expert("Humanoid"), arg)
