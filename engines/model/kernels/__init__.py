"""Compiled single-sample kernels: exact kinematics and rigid-body dynamics of the D3S-800.

Everything the fast path, the kinematics API and the regressor need is derived here once:
every body pose is an exact function of the motor angles and the platform position, and
velocities/accelerations are propagated alongside the positions (value, first and second
time derivative of every vector), so no finite difference enters anywhere.

Conventions (docs/conventions.md):
    arm i      origin a_i (motor joint); x toward the elbow, y = u_i, z = x × y
    forearm ij origin mid-way between its balls; y = v_i (upper ball -> lower ball),
               z = n_i = unit(v_i × u_i) (the rod revolute axis), x = y × z
    rod ik     origin at its middle; x = u_i, z = n_i, y = z × x (k = 0 upper, 1 lower)
    platform   origin P, base axes
Inertial parameters per kind, in the body frame about the body origin, linear order
``[m, m cx, m cy, m cz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`` (PARAMS_PER_BODY = 10).

Singular or out-of-reach configurations return a non-zero status (layout.Status) instead
of NaN: out of reach (no real inverse/forward solution), closure Jacobian singular, forearm
parallel to the motor axis (parallelogram normal undefined).

The kernels live in five modules: workspaces (the named tuples their arguments are grouped
in), vec3 (tuple algebra), jets (kinematics), dynamics (regressor, mass matrix, inverse
dynamics, mechanics), drive (the sampled drive and forward dynamics under it); this package
re-exports their public names.

No kernel here is numba-parallel, and none is inlined at numba's IR level: on the two cores a
run has, the second is busy with the pipeline's figure and CAD workers or another test
worker (one thread each), while numba's parallel transform and IR inlining were most of the
kernels' compile time (docs/performance.md has the figures). A trajectory kernel reuses one
workspace for all its samples.
"""

from pathlib import Path

from ..compiled_cache import refresh

_MODULES = ("workspaces", "vec3", "jets", "dynamics", "drive")
_HERE = Path(__file__).parent
CACHE = (_HERE, "kernels")  # the group's (folder, name) in compiled_cache
refresh(_HERE, "kernels", _MODULES, [_HERE / f"{m}.py" for m in _MODULES]
        + [_HERE.parent / "layout.py", _HERE.parent / "geometry.py"])

# after the refresh: the submodules' compiled functions load their cache on first call
from .drive import forward_rhs, pd_forward, pd_forward_batch, pd_update, quantise  # noqa: E402
from .dynamics import (  # noqa: E402
        N_KIND,
        N_VIRTUAL,
        PARAMS_PER_BODY,
        body_mechanics_traj,
        body_regressor,
        inverse_dynamics_traj,
        mass_bias,
        regressor_from_motion,
        regressor_sample,
        regressor_traj,
        trajectory_outputs,
)
from .jets import (  # noqa: E402
        SINGULAR_TOL,
        bodies_traj,
        body_buffers,
        elbows,
        fk_point,
        fk_traj,
        ik_traj,
        jet_multi,
        jet_multi_into,
        motor_rates_traj,
        singularity_traj,
)
from .workspaces import (  # noqa: E402
        BodyInertias,
        BodyStates,
        DriveLaw,
        DriveSignals,
        Linkage,
        ParameterSet,
        Pose,
        RateInputs,
        Rates,
        body_inertias,
        c_array,
        drive_law,
        drive_signals,
        linkage,
        parameter_set,
)

__all__ = [
    "forward_rhs", "pd_forward", "pd_forward_batch", "pd_update", "quantise",
    "N_KIND", "N_VIRTUAL", "PARAMS_PER_BODY", "body_mechanics_traj", "body_regressor",
    "inverse_dynamics_traj", "mass_bias", "regressor_from_motion",
    "regressor_sample", "regressor_traj", "trajectory_outputs",
    "SINGULAR_TOL", "bodies_traj", "body_buffers", "elbows", "fk_point", "fk_traj", "ik_traj",
    "jet_multi", "jet_multi_into", "motor_rates_traj", "singularity_traj",
    "BodyInertias", "BodyStates", "DriveLaw", "DriveSignals", "ParameterSet", "Linkage", "Pose", "RateInputs", "Rates",
    "body_inertias", "c_array", "drive_law", "drive_signals", "linkage", "parameter_set",
]
