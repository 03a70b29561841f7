"""gymnasium-robotics, the reference the MJX Fetch envs are checked against (tests/test_fetch.py)
and the SB3 peer runs on (benchmarks/peers/), made to run under mujoco 4.x. It imports only numpy (mujoco and gymnasium-robotics when called),
so the peer loads it from its file without vdx's packages."""

import numpy as np


def patch_gymnasium_robotics() -> bool:
    """gymnasium-robotics 1.4.2's joint helpers compare `model.jnt_type[i]` (np.int32) with the
    `mujoco.mjtJoint` enum, which mujoco 4.x no longer makes equal (FetchPush-v4's reset then fails
    an assertion). Replaces the four helpers with ones that compare ints, only when the comparison
    is broken; otherwise unchanged. Returns whether it patched."""
    import mujoco
    from gymnasium_robotics.utils import mujoco_utils as mu

    hinge = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="hinge"/><geom size=".1"/></body></worldbody>'
        '</mujoco>').jnt_type[0]
    if hinge in (mujoco.mjtJoint.mjJNT_HINGE,):  # the helpers' own test (`in` calls enum.__eq__)
        return False

    def width(model, name, vel):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert jid != -1, f"Joint with name '{name}' is not part of the model!"
        kind = int(model.jnt_type[jid])
        n = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6),
             int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}.get(kind, (1, 1))[vel]
        return (model.jnt_dofadr if vel else model.jnt_qposadr)[jid], n

    def getter(vel):
        def get(model, data, name):
            adr, n = width(model, name, vel)
            return (data.qvel if vel else data.qpos)[adr:adr + n].copy()
        return get

    def setter(vel):
        def set_(model, data, name, value):
            adr, n = width(model, name, vel)
            (data.qvel if vel else data.qpos)[adr:adr + n] = np.asarray(value)
        return set_

    mu.get_joint_qpos, mu.get_joint_qvel = getter(0), getter(1)
    mu.set_joint_qpos, mu.set_joint_qvel = setter(0), setter(1)
    return True
