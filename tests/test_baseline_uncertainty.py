"""A diagnosis against a baseline holds the baseline's rigid body; what the baseline's own
uncertainty adds to a named effect's std is its consider covariance A C A^T, with A the
effect's first-order response to the held base parameters (effect_model.held_rigid_sensitivity).
Checked here against refits with the held rigid body moved."""

import copy

import numpy as np
from test_estimation import MOTION, PAPER

from deltabench.engines.model.effects import Effect
from deltabench.estimation.base_model import BaseParameterModel
from deltabench.estimation.effect_model import EffectModel, Term, fit_effects, held_rigid_sensitivity
from deltabench.estimation.prepared import Prepared, torque_timing
from deltabench.estimation.prior import PriorUncertainty
from deltabench.estimation.virtual import VirtualExperiment


def _held(bm, delta):
    """The same rigid-body model with its base parameters moved by delta (the prior's
    representatives moved: the regressor model needs no physical body)."""
    moved = copy.copy(bm)
    moved.pi0 = bm.basis.realise(bm.beta0 + delta, bm.pi0)
    moved.beta0 = bm.basis.values(moved.pi0)
    return moved


def test_an_effects_response_to_the_held_rigid_body_is_its_refit():
    """A 0.3 kg payload fitted with the rigid body held: moving the held platform-end mass by
    +0.02 kg moves the payload by -0.02 kg (its torques are the same column), and a move of
    every base parameter at once moves the payload and a viscous friction by what A says
    (measured: 2e-9 and 6e-4 of the move apart; the bound, 2 %, leaves room for the fit's
    nonlinearity, a delay or tilt would add it)."""
    truth = PAPER.with_effects(Effect("payload_mass", {"m_payload": 0.3}),
                               Effect("viscous_friction", {"b1": 0.5, "b2": 0.5, "b3": 0.5}))
    meas, _ = VirtualExperiment(truth, motion=MOTION, duration=4.0, seed=2).run()
    prep = Prepared(meas, 20.0, torque_timing(meas, "auto"), None)
    bm = BaseParameterModel(PAPER, PriorUncertainty())
    terms = [Term("payload_mass"), Term("viscous_friction")]
    y = prep.tau

    def fit(model_bm):
        m = EffectModel([prep], model_bm, False, terms)
        return fit_effects(m, y, m.initial())

    base = fit(bm)
    A = held_rigid_sensitivity(base)
    k = base.model.names.index("m_payload")
    pe = bm.names.index("platform-end mass")
    assert abs(A[k, pe] + 1.0) < 1e-6
    rng = np.random.default_rng(7)  # seed recorded here: the direction of the joint move
    scale = np.sqrt(np.einsum("ki,ij,kj->k", bm.basis.K, bm.cov0, bm.basis.K))
    for delta in (0.02 * np.eye(bm.count)[pe], 1e-3 * scale * rng.standard_normal(bm.count)):
        moved = fit(_held(bm, delta))
        got, want = moved.values - base.values, A @ delta
        assert np.allclose(got, want, rtol=0.02, atol=1e-9 + 0.02 * np.abs(want).max()), (got, want)
