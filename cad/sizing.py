"""Design aid: size a part's free dimensions so that its mass and principal inertias match
Table 2 (scipy least_squares on the CAD mass properties). Used once to choose the values
written in parameters.py; run it again after changing a material or a part's shape:

    python -m deltabench.cad.sizing arm hub_radius hub_length beam_wall
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from deltabench.engines.model.description import RobotDescription

from . import massprops, parts
from .parameters import DEFAULTS, MATERIALS

# the base is not in Table 2's body list: its mass (kg) and principal inertias (kg m^2)
TABLE2_BASE_MASS, TABLE2_BASE_DIAG = 30.0, (0.52202, 0.52202, 0.88497)


def targets(kind: str):
    if kind == "base":
        return TABLE2_BASE_MASS, np.array(TABLE2_BASE_DIAG)
    b = RobotDescription.paper().bodies[kind]
    I = b.inertia_about([0, 0, 0]) if kind == "arm" else b.inertia_matrix
    return b.mass, np.diag(I)


def achieved(kind: str, params):
    p = massprops.from_shape(parts.BUILDERS[kind](params), MATERIALS[params.material])
    I = massprops.about(p, [0, 0, 0]) if kind == "arm" else p["inertia_com"]
    return p["mass"], np.diag(I)


def size_part(kind: str, free: list[str], mass_weight: float = 10.0):
    m0, I0 = targets(kind)
    p0 = DEFAULTS[kind]
    x0 = np.array([getattr(p0, f) for f in free], float)

    def res(x):
        p = replace(p0, **dict(zip(free, x)))
        try:
            m, I = achieved(kind, p)
        except ValueError:
            return np.full(4, 1e3)
        return np.concatenate([[mass_weight * (m / m0 - 1)], I / I0 - 1])

    sol = least_squares(res, x0, bounds=(0.2 * x0, 5 * x0), x_scale=x0, diff_step=1e-3, max_nfev=200)
    return dict(zip(free, sol.x)), res(sol.x)


if __name__ == "__main__":
    kind, *free = sys.argv[1:]
    best, r = size_part(kind, free)
    print(kind, {k: round(v, 2) for k, v in best.items()}, "relative errors (mass x10, Ixx, Iyy, Izz):",
          np.round(r, 4))
