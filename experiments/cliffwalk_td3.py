"""cliffwalk with TD3 (settings: vdx/presets.py:cliffwalk).

python -m vdx.run --config experiments/cliffwalk_td3.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import cliffwalk


def get_config(arg=None):
    return variant(cliffwalk("td3"), arg)
