"""The point mass imitating a demonstrated path with VDI, from 15 demonstrated states and no
reward (settings: vdx/presets.py:pointmass_imitation; demos/pointmass_path.npz, scripted).

python -m vdx.run --config experiments/pointmass_vdi.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import pointmass_imitation


def get_config(arg=None):
    c = pointmass_imitation("vdi")
    c.demos.every = 2  # every second state of the 30-step demonstration, no actions
    return variant(c, arg)
