"""Fetch manipulation tasks on MuJoCo MJX (gymnasium-robotics' FetchReach/Push/Slide-v4 semantics).

Registered names (`envs.make(name, **settings)`; settings: see `FetchEnv.__init__`):
  FetchReach, FetchPush, FetchSlide            the originals (distance_threshold 0.05)
  FetchPush-small-goal                         FetchPush with distance_threshold 0.005
  FetchSlide-noise                             FetchSlide with action_noise exp(-1): the executed
                                               action is a + mean(a**2) * N(0, I) * exp(-1)
"""
import math

from envs.core import register
from envs.fetch.base import (FetchEnv, FetchPush, FetchReach, FetchSlide, mat2euler, quat_to_mat,
                             slide_normalize)


def push_small_goal(**kwargs) -> FetchPush:
    kwargs.setdefault("distance_threshold", 0.005)
    return FetchPush(**kwargs)


def slide_noise(**kwargs) -> FetchSlide:
    kwargs.setdefault("action_noise", math.exp(-1.0))
    return FetchSlide(**kwargs)


register("FetchReach", FetchReach)
register("FetchPush", FetchPush)
register("FetchSlide", FetchSlide)
register("FetchPush-small-goal", push_small_goal)
register("FetchSlide-noise", slide_noise)

__all__ = ["FetchEnv", "FetchReach", "FetchPush", "FetchSlide", "mat2euler", "quat_to_mat",
           "slide_normalize"]
