"""pointmass with TD3+UVD (settings: vdx/presets.py:pointmass).

python -m vdx.run --config experiments/pointmass_uvd.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import pointmass


def get_config(arg=None):
    return variant(pointmass("uvd"), arg)
