"""cliffwalk with TD3+UVD (settings: vdx/presets.py:cliffwalk).

python -m vdx.run --config experiments/cliffwalk_uvd.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import cliffwalk


def get_config(arg=None):
    return variant(cliffwalk("uvd"), arg)
