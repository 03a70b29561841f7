"""Scripted (hand-written, memoryless) policies for the Fetch tasks.

They read only the 25-D (Reach: 10-D) observation and the desired goal, so the same function drives
vdx's MJX env (`xp=jax.numpy`) and gymnasium-robotics' original (`xp=numpy`): the fidelity tests
run both from the same start. Batched over leading axes.
"""

from __future__ import annotations

import numpy as np

_FINGER_HALF_DEPTH = 0.0135  # finger box half size along the push direction
_OBJECT_HALF = 0.025


def reach_policy(obs, goal, xp=np, gain: float = 1.0):
    """Move the grip site straight at the goal."""
    a = xp.clip(gain * (goal - obs[..., 0:3]) / 0.05, -1.0, 1.0)
    return xp.concatenate([a, xp.zeros_like(a[..., :1])], -1)


def push_policy(obs, goal, xp=np, gain: float = 1.0, damping: float = 1.0,
                push_speed: float = 0.5, table_z: float = 0.4):
    """Get behind the object (on the far side from the goal), lower the fingers to the object's
    height, then push it along the object-to-goal line, steering to keep the line. The gripper
    travels raised (fingers above the object) when its straight path to the approach point passes
    near the object."""
    grip, obj = obs[..., 0:3], obs[..., 3:6]
    norm = lambda v: xp.sqrt(xp.sum(v ** 2, -1, keepdims=True))
    to_goal = goal[..., :2] - obj[..., :2]
    dist = norm(to_goal)
    u = to_goal / xp.maximum(dist, 1e-6)
    rel = grip[..., :2] - obj[..., :2]
    along = xp.sum(rel * u, -1, keepdims=True)
    perp = rel - along * u
    contact = _OBJECT_HALF + _FINGER_HALF_DEPTH + 0.001  # gripper centre to object centre
    behind = obj[..., :2] - u * (contact + 0.02)
    path = behind - grip[..., :2]
    to_behind = norm(path)
    # closest approach of the straight path grip -> behind to the object's centre
    s = xp.clip(xp.sum((obj[..., :2] - grip[..., :2]) * path, -1, keepdims=True)
                / xp.maximum(to_behind ** 2, 1e-9), 0.0, 1.0)
    blocked = norm(grip[..., :2] + s * path - obj[..., :2]) < 0.065
    low = grip[..., 2:3] < obj[..., 2:3] + 0.03
    aligned = (along < -contact + 0.008) & (norm(perp) < 0.015) & low
    low_z = table_z + 0.02  # grip site at the object's centre height
    high_z = obj[..., 2:3] + 0.07  # fingers clear the object's top
    raised = grip[..., 2:3] > obj[..., 2:3] + 0.05
    # travel raised while the way to the approach point is blocked; descend once above it
    travel_high = ~aligned & (to_behind > 0.03) & blocked
    push_xy = goal[..., :2] - u * contact - 2.0 * perp
    target_xy = xp.where(aligned, push_xy, behind)
    # while climbing over the object, hold xy until the fingers clear it
    target_xy = xp.where(travel_high & ~raised, grip[..., :2], target_xy)
    target_z = xp.where(travel_high, high_z, low_z)
    target = xp.concatenate([target_xy, target_z], -1)
    # obs[20:23] is the grip's displacement over the last step: lead by it to damp overshoot
    a = xp.clip(gain * (target - grip - damping * obs[..., 20:23]) / 0.05, -1.0, 1.0)
    # push gently so the object stays against the fingers
    a = xp.where(aligned, xp.clip(a, -push_speed, push_speed), a)
    a = xp.where(dist < 0.01, xp.zeros_like(a), a)
    return xp.concatenate([a, xp.zeros_like(a[..., :1])], -1)
