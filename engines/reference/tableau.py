"""scipy's DOP853 (solve_ivp, scipy 1.11+ rk.py) as data: its tableau and step control, which
the compiled integrator (dop853.py) and the prescribed motion's stage table (prescribed.py)
read, so that the compiled run takes the steps solve_ivp takes."""

from __future__ import annotations

import numpy as np

# scipy keeps these coefficients in a private module only; they are data, read as they are.
from scipy.integrate._ivp import dop853_coefficients as _dop

N_STAGES = _dop.N_STAGES
A = np.ascontiguousarray(_dop.A[:N_STAGES, :N_STAGES])
B = np.ascontiguousarray(_dop.B)
C = np.ascontiguousarray(_dop.C[:N_STAGES])
E3 = np.ascontiguousarray(_dop.E3)
E5 = np.ascontiguousarray(_dop.E5)
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
ORDER_ERROR = 7  # DOP853.error_estimator_order
ERROR_EXPONENT = -1.0 / (ORDER_ERROR + 1)
