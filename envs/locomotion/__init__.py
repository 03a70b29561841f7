"""MuJoCo locomotion on MJX with gymnasium's -v5 semantics (see `envs/locomotion/base.py`).

Registered names (`envs.make(name, **settings)`; settings: `LocomotionEnv.__init__` and each
class's `defaults`; `previous_action=True` appends the previous action on any of them):
  HalfCheetah, Hopper, Walker2d, Ant, Humanoid   gymnasium's HalfCheetah/Hopper/Walker2d/Ant/
                                                 Humanoid-v5 (observations 17, 11, 17, 105, 348)
  HalfCheetah-NonExploitable                     17-D observation without the root x-velocity
                                                 (qvel[0], obs index 8): 16-D; never terminates
  Humanoid-NonExploitable                        qpos[2:] + qvel[2:] (43) + previous action (17)
                                                 = 60-D; never terminates; -5 on every step with
                                                 qpos[2] outside (1, 2) (on an alive bonus paid
                                                 every step: the authors' gym-v2 reward)
"""

from envs.core import register
from envs.locomotion.base import (Ant, HalfCheetah, Hopper, Humanoid, LocomotionData,
                                  LocomotionEnv, Walker2d)


def half_cheetah_non_exploitable(**kwargs) -> HalfCheetah:
    """The authors' NVHalfCheetah-v2 on the -v5 model: obs without qvel[0] (16-D)."""
    kwargs.setdefault("observation", "no_x_velocity")
    return HalfCheetah(**kwargs)


def humanoid_non_exploitable(**kwargs) -> Humanoid:
    """The authors' NoComHumanoid-v2 (+ ActionEnv) on the -v5 model: obs qpos[2:], qvel[2:] and
    the previous action (60-D); no termination; alive bonus 5 every step and -5 on every fallen
    step (qpos[2] outside (1, 2))."""
    for k, v in dict(observation="no_xy", previous_action=True, terminate_when_unhealthy=False,
                     survive_reward_always=True, fall_penalty=5.0).items():
        kwargs.setdefault(k, v)
    return Humanoid(**kwargs)


register("HalfCheetah", HalfCheetah)
register("Hopper", Hopper)
register("Walker2d", Walker2d)
register("Ant", Ant)
register("Humanoid", Humanoid)
register("HalfCheetah-NonExploitable", half_cheetah_non_exploitable)
register("Humanoid-NonExploitable", humanoid_non_exploitable)

__all__ = ["LocomotionEnv", "LocomotionData", "HalfCheetah", "Hopper", "Walker2d", "Ant",
           "Humanoid", "half_cheetah_non_exploitable", "humanoid_non_exploitable"]
