"""The point mass imitating a demonstrated path by behaviour cloning on its 30 state-action pairs
(settings: vdx/presets.py:pointmass_imitation; demos/pointmass_path.npz, scripted).

python -m vdx.run --config experiments/pointmass_bc.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import pointmass_imitation


def get_config(arg=None):
    return variant(pointmass_imitation("bc"), arg)
