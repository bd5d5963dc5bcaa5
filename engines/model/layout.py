"""Layouts shared by the compiled kernels and the Python around them: the body indices, the
packed joint-effect array and the kinematic status codes. numba reads module-level ints as
compile-time constants, so the kernels use these very names; nothing else may restate them."""

from __future__ import annotations

from enum import IntEnum

# Bodies: the three arms, two forearms per chain (a, b), two rods per chain (upper, lower),
# the platform.
FIRST_ARM, FIRST_FOREARM, FIRST_ROD, PLATFORM, N_BODIES = 0, 3, 9, 15, 16

# Geometry.kernel_array: R, L_arm, L_forearm, w, r, s, then 1.0 with connecting rods, 0.0
# without (each forearm then turns without spin: omega = v x v', its mass symmetric about v).
RODS_SLOT = 6

# Standard parameters per body kind: [m, mc_x, mc_y, mc_z, Io_xx, Io_xy, Io_xz, Io_yy, Io_yz, Io_zz]
# (first moment m c, inertia about the body-frame origin).
PARAMS_PER_BODY = 10

# The joint-effect array (effects.joint_array): per joint rotor inertia, viscous and Coulomb
# friction, then the velocity that regularises Coulomb's sign.
ROTOR, VISCOUS, COULOMB, COULOMB_SCALE, JOINT_ARRAY_SIZE = 0, 3, 6, 9, 10


class Status(IntEnum):
    """Why a kinematic or dynamic kernel stopped (kinematics.STATUS_TEXT says it in words)."""
    OK = 0
    OUT_OF_REACH = 1
    SINGULAR = 2
    FOREARM_PARALLEL = 3
    PLATFORM_SINGULAR = 4


# the plain ints the compiled kernels return
OK, OUT_OF_REACH, SINGULAR, FOREARM_PARALLEL, PLATFORM_SINGULAR = (int(s) for s in Status)
