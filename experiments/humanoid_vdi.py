"""VDI on Humanoid-NonExploitable (43-D observation + the previous action) from one demonstrated
trajectory: 50 pairs (s_{t+1}, a_t), no reward (the authors' settings:
vdx/presets.py:locomotion_vdi; spec: ../shared/docs/vdi-spec.md). Imitates
demos/humanoid_nonexploitable.npz (shipped: 16 episodes of a brax PPO expert, returns 7835-7957;
demos/README.md says how it was made); the smoke variant uses a scripted 200-step recording
(demos/record_scripted.py), not an expert.

python -m vdx.run --config experiments/humanoid_vdi.py[:smoke] [--config.num_seeds=3]
Fallen steps: eval_fall_fraction (the env's fall penalty, per step of the evaluation episodes).
"""
from vdx.config import variant
from vdx.presets import locomotion_vdi

SMOKE_DEMOS = "demos/humanoid_nonexploitable_smoke.npz"


def get_config(arg=None):
    c = variant(locomotion_vdi("humanoid"), arg)
    if arg == "smoke":
        c.demos.path = SMOKE_DEMOS
    return c
