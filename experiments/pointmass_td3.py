"""pointmass with TD3 (settings: vdx/presets.py:pointmass).

python -m vdx.run --config experiments/pointmass_td3.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import pointmass


def get_config(arg=None):
    return variant(pointmass("td3"), arg)
