"""Fetch push with TD3, the authors' settings (vdx/presets.py:fetch; Figure 2).

python -m vdx.run --config experiments/fetch_push_td3.py[:smoke]
"""
from vdx.config import variant
from vdx.presets import fetch


def get_config(arg=None):
    return variant(fetch("push", "td3"), arg)
