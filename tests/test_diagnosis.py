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

import numpy as np
import pytest

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.scenario import FourierMotion
from deltabench.estimation.diagnosis import Diagnosis, diagnose
from deltabench.estimation.virtual import HIDDEN_EFFECTS, hidden_effect_experiment
from deltabench.reports.diagnosis_plots import write_diagnosis

PAPER = RobotDescription.paper()
DURATION = 1.5


def run(ids, engine="reference", seed=1, out=None, masses_differ=False, rigid=None, **kw):
    exp = hidden_effect_experiment(ids, engine=engine, duration=kw.pop("duration", DURATION), seed=seed,
                                   masses_differ=masses_differ, **kw)
    meas, _ = exp.run()
    meas.path = f"hidden_{'_'.join(ids) or 'none'}_{engine}_{seed}.csv"
    # with the masses known the nominal is this robot's rigid body (held, as a baseline);
    # with them differing its base parameters are re-identified first
    res = diagnose([meas], PAPER, rigid=rigid or ("base" if masses_differ else "held"))
    if out is not None:
        write_diagnosis(res.to_json(), out)
    return res


def check_named(res, ids):
    found = [e["id"] for e in res.effects]
    assert sorted(found) == sorted(ids), found
    for e in res.effects:
        true, joints = HIDDEN_EFFECTS[e["id"]]
        assert tuple(e["joints"]) == joints
        for n, v in true.items():
            ref = 1.0 if n[0] == "k" else 0.0  # a gain's size is its distance from one
            assert abs(e["parameters"][n] - v) <= 0.15 * abs(v - ref), (n, e["parameters"][n], v)
    g = res.gap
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


def _truth_base(ids, seed=1, duration=8.0, masses_differ=True):
    from deltabench.engines.model import base_parameters as bp

    exp = hidden_effect_experiment(ids, engine="fastpath", duration=duration, seed=seed, masses_differ=masses_differ)
    return bp.for_description(PAPER).values(exp.truth.standard_parameters())


@pytest.mark.parametrize("effect", sorted(HIDDEN_EFFECTS))
def test_each_effect_named_with_rigid_body_re_identified(effect):
    """Against the nominal description (the masses differ from it), the rigid-body base
    parameters are re-identified first. An effect they cannot absorb is named as before; a
    payload is a move of the platform-end mass, named as what that change could also be; a
    rotor inertia shows only in its differences between joints (their common part is the arm's
    inertia about the axis)."""
    # the payload alone on a robot whose masses are the nominal ones, so that the platform-end
    # mass moves by the payload's 0.3 kg only (with the masses differing, they cancel it)
    res = run([effect], engine="fastpath", duration=8.0, masses_differ=effect != "payload_mass", rigid="base")
    beta_true = _truth_base([effect], masses_differ=effect != "payload_mass")
    items = res.base_parameters["items"]
    if effect == "payload_mass":
        assert res.effects == []
        change = [c for c in res.rigid_body_changes if c["name"] == "platform-end mass"][0]
        assert "payload_mass" in change["could_also_be"]
        assert change["value"] - change["nominal"] == pytest.approx(0.3, abs=3 * change["std"])
    elif effect == "rotor_inertia":
        (e,) = res.effects
        assert e["id"] == "rotor_inertia" and len(e["joints"]) < 3
        true = HIDDEN_EFFECTS[effect][0]
        left = [j for j in (1, 2, 3) if j not in e["joints"]]
        ref = np.mean([true[f"J{j}"] for j in left])
        for n, v in e["parameters"].items():  # the difference to the joints left out
            assert abs(v - (true[n] - ref)) <= 0.15 * max(abs(true[n] - ref), 2e-3), (n, v)
        items = [it for it in items if it["name"] != "arm inertia about the motor axis"]
        beta_true = [b for b, it in zip(beta_true, res.base_parameters["items"])
                     if it["name"] != "arm inertia about the motor axis"]
    else:
        check_named(res, [effect])
    if effect == "coulomb_friction":
        # the data's friction is tanh(qd / 1e-3) of the true velocity, the model's the filtered
        # sign of the measured one: they differ at each reversal, which moves rigid-body base
        # parameters by 3-5 sigma (arm first moment across the arm 7e-3 kg m, forearm inertia
        # zz 1e-2 kg m^2, measured): the friction itself is named within 15 % (above)
        return
    for it, bt in zip(items, beta_true):
        assert abs(it["value"] - bt) <= 3 * it["std"], (it["name"], it["value"], bt, it["std"])


def test_clean_reference_data_names_nothing():
    res = run([])
    assert res.effects == []


def test_realistic_sampling_with_sticking_dry_friction():
    """Quantised encoder in the PD loop, torque held and logged at 1 kHz, and Coulomb friction
    large enough to hold the arms still through the 0.2 s start at rest and at every velocity
    reversal: only the friction is named, not an artefact of the sampling."""
    motion = FourierMotion.random(7, amplitude=0.15, harmonics=4, fade=0.4)
    res = run(["coulomb_friction"], engine="fastpath", duration=4.0, motion=motion, masses_differ=True)
    check_named(res, ["coulomb_friction"])


def test_a_repeated_candidate_enters_the_model_once():
    """Two terms of one effect would add its friction (or multiply its gain) twice."""
    d = Diagnosis(candidates=("viscous_friction", "torque_gain", "viscous_friction"))
    assert d.candidates == ("viscous_friction", "torque_gain")
