"""What every engine must show (issue #4): the virtual-work holding torque, the energy
balance of the paper scenario, and its joints closed, each bound from that engine's known
error (docs/engines.md), measured values beside them."""


import numpy as np
import pytest

from deltabench.engines.model import checks
from deltabench.engines.model import scenario as S
from deltabench.engines.registry import LIBRARIES, available, create, installed

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# engine: (holding torque error N m after start-up, |work - energy| J over 0.3 s, closure gap m)
BOUNDS = {
    "fastpath": (1e-9, 1e-6, 1e-13),  # exact; Simpson on the power: 1.8e-9 J; 2.5e-16 m
    "reference": (1e-9, 1e-6, 1e-12),  # DOP853 + projection: 1.8e-9 J; 2.0e-15 m
    "exudyn": (5e-5, 1e-5, 1e-10),  # Newton 1e-10, gen-alpha: 9e-8 J; 9e-13 m
    # semi-implicit Euler at 1 ms, iterative solver at 1 x 70 passes (the settings that meet the
    # speed target): solver residual 1.7e-5 N m; 4.1e-3 J (first order: 5.4e-4 J at 0.1 ms);
    # closure drift 1.9e-6 m (3e-7 m at 0.1 ms and 200 passes)
    "pybullet": (5e-5, 1e-2, 5e-6),
    # RK4 at 0.25 ms, loops of time constant 1 ms at MuJoCo's stiffest impedance, settled at
    # rest before the run: 6.5e-10 N m; 3.2e-6 J; 1.6e-9 m (the loops' give under load)
    "mujoco": (1e-6, 1e-4, 1e-7),
    # RK4 (Munthe-Kaas) at 1 ms on constraintDynamics, Baumgarte at 0.1 s: 1.4e-11 N m;
    # 1.6e-6 J (the reported torque is the reference acceleration's, the applied one adds the
    # drive's correction of 2.8e-9 rad); 4.4e-12 m
    "pinocchio": (1e-9, 1e-5, 1e-9),
}


@pytest.mark.parametrize("name", available())
def test_engine_statics_energy_and_closure(name, paper_desc):
    if name not in installed([name]):
        pytest.skip(f"{name}: its library ({', '.join(LIBRARIES.get(name, ()))}) is not installed")
    tau_tol, energy_tol, closure_tol = BOUNDS[name]
    eng = create(name, paper_desc)
    hold = eng.run(S.Scenario("hold", 0.01, S.Kinematic(S.Hold())))
    assert np.abs(hold.tau[-1] - checks.virtual_work_torque(paper_desc)).max() < tau_tol
    tr = eng.run(S.paper_scenario(0.3))
    eb = checks.energy_balance(tr, paper_desc)
    assert abs(eb["error_J"]) < energy_tol, eb
    assert abs(eb["energy_change_J"]) > 1.0  # not vacuous: the platform descends
    assert checks.closure_residual(tr, paper_desc.geometry).max() < closure_tol


# engine: (a parameter change against a rebuild, N m; the changed robot's holding torque against
# its virtual work, N m): MuJoCo and Pinocchio rebuild their model (bitwise), pybullet rebuilds its
# URDFs (its solver's warm start differs in the last digits; residual 1.7e-5 N m, above)
REBUILD = {"pybullet": (1e-9, 5e-5), "mujoco": (1e-12, 1e-8), "pinocchio": (1e-12, 1e-9)}


@pytest.mark.parametrize("name", sorted(REBUILD))
def test_parameter_change_equals_rebuild(name, paper_desc):
    if name not in installed([name]):
        pytest.skip(f"{name}: its library ({', '.join(LIBRARIES.get(name, ()))}) is not installed")
    same, vw = REBUILD[name]
    hold = S.Scenario("hold", 0.01, S.Kinematic(S.Hold()))
    new = paper_desc.with_params(m_arm=3.19, m_platform=1.09)
    eng = create(name, paper_desc)
    eng.set_description(new)
    a, b = eng.run(hold), create(name, new).run(hold)
    assert np.abs(a.tau - b.tau).max() < same
    assert np.abs(a.tau[-1] - checks.virtual_work_torque(new)).max() < vw
