"""The point mass imitating a demonstrated path with GAIL (PPO + a state discriminator) from the
15 demonstrated states VDI gets, no reward (settings: vdx/presets.py:pointmass_gail;
demos/pointmass_path.npz, scripted).

python -m vdx.run --config experiments/pointmass_gail.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import gail_smoke, pointmass_gail


def get_config(arg=None):
    c = variant(pointmass_gail(), arg)
    return gail_smoke(c) if arg == "smoke" else c
