import json

import numpy as np
import pytest

from deltabench.engines.model.description import PAPER_TABLE3, ParameterView, RobotDescription
from deltabench.engines.model.effects import Effect
from deltabench.engines.model.geometry import Geometry


def test_table2_frames(paper_desc):
    arm = paper_desc.bodies["arm"]
    # Table 2's arm inertia is read about the motor joint (docs/conventions.md); stored about the COM
    assert np.allclose(np.diag(arm.inertia_about([0, 0, 0])), [0.0051, 0.12448, 0.125448])
    assert np.allclose(arm.com, [0.185, 0, 0])
    for k in ("arm", "forearm", "rod", "platform"):
        assert paper_desc.bodies[k].physically_consistent()
    assert paper_desc.moving_mass() == pytest.approx(3 * 3 + 6 * 1.65 + 6 * 0.2 + 0.9)


def test_parameter_view_roundtrip(paper_desc):
    names = ["m_arm", "m_forearm", "m_rod", "m_platform", "I_arm_yy", "c_arm_x", "I_forearm_xy"]
    view = ParameterView(names)
    v = view.get(paper_desc)
    new = view.set(paper_desc, v * 1.1 + 0.001)
    assert np.allclose(view.get(new), v * 1.1 + 0.001)
    assert new.bodies["forearm"].inertia[1][0] == new.bodies["forearm"].inertia[0][1]
    assert paper_desc.bodies["arm"].mass == 3.0  # immutable original
    t3 = paper_desc.with_masses({k[2:]: v[1] for k, v in PAPER_TABLE3.items()})
    assert t3.bodies["rod"].mass == 0.3


def test_standard_parameters_roundtrip(paper_desc):
    from deltabench.engines.model.description import BodyInertia

    for b in paper_desc.bodies.values():
        back = BodyInertia.from_standard(b.standard())
        assert np.allclose(back.inertia_matrix, b.inertia_matrix, atol=1e-15)
        assert np.allclose(back.com, b.com)


def test_effect_parameters_reachable(paper_desc):
    d = paper_desc.with_effects(Effect("viscous_friction", {"b1": 2.0}))
    assert ParameterView(["b1", "b2"]).get(d).tolist() == [2.0, 0.0]
    d2 = d.with_params(b2=1.5)
    assert d2.joint_effects()[3:6].tolist() == [2.0, 1.5, 0.0]
    with pytest.raises(ValueError, match="unknown effect id"):
        Effect("magic")
    with pytest.raises(KeyError, match="unknown parameter 'zz'"):
        paper_desc.with_params(zz=1.0)


def test_bad_mass_property_files_named(tmp_path):
    f = tmp_path / "mp.json"
    f.write_text("{not json")
    with pytest.raises(ValueError, match=f"{f}: cannot read"):
        RobotDescription.from_file(f)
    data = json.loads(RobotDescription.paper().source and open(RobotDescription.paper().source).read())
    del data["bodies"]["rod"]["mass"]
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"field 'bodies.rod.mass' missing"):
        RobotDescription.from_file(f)
    data["bodies"]["rod"]["mass"] = -1
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"field 'bodies.rod.mass' must be positive"):
        RobotDescription.from_file(f)


def test_geometry_validation():
    with pytest.raises(ValueError, match=r"Geometry.L_arm must be a positive"):
        Geometry(L_arm=-0.1)
