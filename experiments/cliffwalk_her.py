"""cliffwalk with TD3+HER (settings: vdx/presets.py:cliffwalk).

python -m vdx.run --config experiments/cliffwalk_her.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import cliffwalk


def get_config(arg=None):
    return variant(cliffwalk("her"), arg)
