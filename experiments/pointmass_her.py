"""pointmass with TD3+HER (settings: vdx/presets.py:pointmass).

python -m vdx.run --config experiments/pointmass_her.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import pointmass


def get_config(arg=None):
    return variant(pointmass("her"), arg)
