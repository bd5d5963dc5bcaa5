"""The discrepancy workflow on data with hidden effects.

Two settings. (1) Data from a different engine -- the reference DAE (redundant coordinates
and multipliers; the diagnosis runs on the fast path's reduction) -- 1.5 s long, the masses
known (held at their true, nominal values): every effect alone and two together. (2) 8 s of
fast-path data where the arm, forearm and rod masses differ from the nominal ones and are
re-estimated with every effect: on short data a payload trades against the forearm and rod
masses (their platform ends ride with it), which 8 s of excitation separates.
The first-order engines are not used as data sources: under a sampled drive their step error
(0.06 N m rms at 0.125 ms) exceeds the 0.03 N m noise floor and reads as a time delay of
about 0.1 ms (measured), which the workflow rightly names."""

import json

import pytest

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.estimation.diagnosis import diagnose
from deltabench.estimation.virtual import HIDDEN_EFFECTS, hidden_effect_experiment

PAPER = RobotDescription.paper()
DURATION = 1.5


def run(ids, engine="reference", seed=1, out=None, masses_differ=False, **kw):
    exp = hidden_effect_experiment(ids, engine=engine, duration=kw.pop("duration", DURATION), seed=seed,
                                   masses_differ=masses_differ, **kw)
    meas, _ = exp.run()
    meas.path = f"hidden_{'_'.join(ids) or 'none'}_{engine}_{seed}.csv"
    base = ["m_arm", "m_forearm", "m_rod"] if masses_differ else []
    return diagnose([meas], PAPER, out, base_names=base)


def check_named(res, ids):
    found = [e["id"] for e in res["effects"]]
    assert sorted(found) == sorted(ids), found
    for e in res["effects"]:
        true, joints = HIDDEN_EFFECTS[e["id"]]
        assert tuple(e["joints"]) == joints
        for n, v in true.items():
            ref = 1.0 if n[0] == "k" else 0.0  # a gain's size is its distance from one
            assert abs(e["parameters"][n] - v) <= 0.15 * abs(v - ref), (n, e["parameters"][n], v)
    g = res["gap"]
    assert g["after"] <= 1.3 * g["noise_floor"]
    assert g["before"] > g["after"]


@pytest.mark.parametrize("effect", sorted(HIDDEN_EFFECTS))
def test_each_hidden_effect_is_named(effect, tmp_path):
    res = run([effect], out=tmp_path)
    check_named(res, [effect])
    saved = json.loads((tmp_path / "diagnosis.json").read_text())
    assert saved["effects"][0]["id"] == effect and saved["effects"][0]["units"]
    assert (tmp_path / "gap_shrink.png").exists() and (tmp_path / "index.html").exists()


def test_two_hidden_effects_are_both_named():
    check_named(run(["viscous_friction", "payload_mass"]), ["viscous_friction", "payload_mass"])


@pytest.mark.parametrize("effect", sorted(HIDDEN_EFFECTS))
def test_each_effect_named_with_masses_re_estimated(effect):
    res = run([effect], engine="fastpath", duration=8.0, masses_differ=True)
    check_named(res, [effect])
    for n, true in (("m_arm", 3.19), ("m_forearm", 1.36), ("m_rod", 0.3)):
        assert res["base_parameters"][n]["value"] == pytest.approx(true, rel=0.02)


def test_clean_reference_data_names_nothing():
    res = run([])
    assert res["effects"] == []


def test_clean_data_false_alarms_over_ten_seeds():
    """At most one false alarm in ten seeds (excitation and noise drawn from each seed)."""
    named = 0
    for seed in range(10):
        res = run([], engine="fastpath", seed=200 + seed, duration=4.0, masses_differ=True)
        named += len(res["effects"])
    assert named <= 1


def test_realistic_sampling_with_sticking_dry_friction():
    """Quantised encoder in the PD loop, torque held and logged at 1 kHz, and Coulomb friction
    large enough to hold the arms still through the 0.2 s start at rest and at every velocity
    reversal: only the friction is named, not an artefact of the sampling."""
    motion = FourierMotion.random(7, amplitude=0.15, harmonics=4, fade=0.4)
    res = run(["coulomb_friction"], engine="fastpath", duration=4.0, motion=motion, masses_differ=True)
    check_named(res, ["coulomb_friction"])
