"""Every engine carries the effects of the library (their ids) the same way: joint friction
and rotor inertia, payload, gravity tilt. Checked against the fast path, kinematically and
under the sampled PD drive."""


import numpy as np
import pytest

from deltabench.engines.model import mechanics
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.effects import Effect
from deltabench.engines.model.scenario import paper_pd_scenario, paper_scenario
from deltabench.engines.registry import create

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
EFFECTS = (Effect("rotor_inertia", {"J1": 0.05, "J2": 0.04, "J3": 0.03}),
           Effect("viscous_friction", {"b1": 2.0, "b2": 2.5, "b3": 3.0}),
           Effect("coulomb_friction", {"fc1": 1.0, "fc2": 0.8, "fc3": 1.2}),
           Effect("payload_mass", {"m_payload": 0.4}))
DESC = RobotDescription.paper().with_effects(*EFFECTS)


def test_rotor_keeps_the_arm_inertia_physical():
    _, _, I = mechanics.body_inertias(DESC)
    for i in range(3):
        ev = np.sort(np.linalg.eigvalsh(I[i]))
        assert ev[0] + ev[1] >= ev[2]  # pybullet zeroes an inertia that breaks this


@pytest.mark.parametrize("engine, bound", [("exudyn", 0.05), ("pybullet", 0.05), ("reference", 1e-6)])
def test_effects_kinematic_torques(engine, bound):
    """Tolerances: each engine's known torque error on the paper scenario without effects
    (test_exudyn / test_pybullet: <= 0.05 N m RMS), the reference its DAE tolerance."""
    sc = paper_scenario(0.3)
    a = create("fastpath", DESC).run(sc).tau
    b = create(engine, DESC).run(sc).tau
    rms = np.sqrt(np.mean((a - b) ** 2))
    assert rms < bound, rms
    # and the effects are large enough to matter: the same run without them differs
    c = create("fastpath", RobotDescription.paper()).run(sc).tau
    assert np.sqrt(np.mean((a - c) ** 2)) > 20 * rms


@pytest.mark.parametrize("engine", ["exudyn", "pybullet"])
def test_effects_under_sampled_drive(engine):
    """First-order engines: Richardson from 1 ms and 0.5 ms lands within 5e-6 rad of the
    exact fast path over 0.3 s (2e-6 without effects), 20x closer than the 1 ms run."""
    sc = paper_pd_scenario(0.3)
    a = create("fastpath", DESC).run(sc).q
    q1 = create(engine, DESC, step=1e-3).run(sc).q
    q2 = create(engine, DESC, step=5e-4).run(sc).q
    rich = np.abs(2 * q2 - q1 - a).max()
    assert rich < 5e-6 and rich < np.abs(q1 - a).max() / 20


def test_gravity_tilt_changes_holding_torque_as_virtual_work():
    from deltabench.engines.model import checks
    from deltabench.engines.model.scenario import Hold, Kinematic, Scenario

    tilt = RobotDescription.paper().with_effects(Effect("gravity_tilt", {"tilt_x": 0.02}))
    hold = Scenario("hold", 0.002, Kinematic(Hold()), output_rate_hz=1000)
    vw = checks.virtual_work_torque(tilt)
    for engine in ("fastpath", "exudyn", "reference"):
        tau = create(engine, tilt).run(hold).tau[0]
        assert np.abs(tau - vw).max() < 1e-6, engine
    assert np.abs(vw - checks.virtual_work_torque(RobotDescription.paper())).max() > 0.05
