"""Fetch slide with TD3+HER, the authors' settings (vdx/presets.py:fetch; Figure 2).

python -m vdx.run --config experiments/fetch_slide_her.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import fetch


def get_config(arg=None):
    return variant(fetch("slide", "her"), arg)
