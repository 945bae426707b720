"""Batched fixed-step RK4 against the reference DOP853 solves (rtol 1e-10) of the same tests.

Stated tolerances: identified frequencies within 3e-7 relative (RK4's phase error at
ω·h ≤ 0.06 is ≤ (ωh)⁴/120 ≈ 1.1e-7); maneuver residuals within 1e-6 m absolute (the paper's
unshaped residuals are metres, the shaped ones centimetres).
"""

from __future__ import annotations

import numpy as np
import pytest

from shapegen.dynamics import envelope as env
from shapegen.dynamics import fixedstep
from shapegen.dynamics import identify
from shapegen.dynamics import multibody
from shapegen.shaping.convolution import convolve
from shapegen.dynamics.crane import CraneParameters
from shapegen.shaping.shapers import um_ei

# The envelope's corners: shortest rope with the largest offset (fastest ringing) and the
# longest rope with the smallest offset (slowest sway, longest record).
CORNERS = [(10.0, 3.295), (30.0, 1.295)]


def _integrate_each_batch_once(monkeypatch):
    """fixedstep.integrate remembering its last call: a call with exactly the same arguments
    gets (a copy of) the same states instead of stepping them again. The two methods of
    identify_batch read the same records; with other arguments it integrates afresh."""
    real, last = fixedstep.integrate, {}

    def same(x, y):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return np.array_equal(x, y)
        return type(x) is type(y) and x == y

    def integrate(*args, **kw):
        if not ("args" in last and len(args) == len(last["args"]) and kw.keys() == last["kw"].keys()
                and all(map(same, args, last["args"])) and all(same(kw[k], last["kw"][k]) for k in kw)):
            last.update(args=args, kw=kw, states=real(*args, **kw))
        return last["states"].copy()
    monkeypatch.setattr(fixedstep, "integrate", integrate)


def test_free_decay_identification_matches_dop853(monkeypatch):
    # The two corners also have records of different lengths (30 periods: 190 s and 330 s)
    # in one batch: each is cut to its own length.
    configs = [CraneParameters().with_geometry(ell, r) for ell, r in CORNERS]
    _integrate_each_batch_once(monkeypatch)
    fit, fft = env.identify_batch(configs), env.identify_batch(configs, method="fft")
    for i, c in enumerate(configs):
        for mode in (1, 2):
            ref = identify.mode_estimates_hz(c, mode)      # one DOP853 record, both estimates
            assert fit[i][mode - 1] == pytest.approx(ref["fit"], rel=3e-7)
            assert fft[i][mode - 1] == pytest.approx(ref["fft"], rel=3e-7)


@pytest.mark.parametrize("shaped", [False, True])
def test_maneuver_residuals_match_dop853(shaped):
    configs = [CraneParameters().with_geometry(ell, r) for ell, r in CORNERS]
    t, a = convolve(um_ei(0.12, 0.0, 0.05), um_ei(0.5, 0.0, 0.05)) if shaped else (None, None)
    batch = env.maneuver_residuals_batch(configs, t, a, 16.0, 2.0, 20.0)
    ref = [multibody.maneuver_residual(c, t, a, 16.0, 2.0, 20.0) for c in configs]
    assert batch == pytest.approx(ref, abs=1e-6)


def test_states_match_simulate_trolley_through_velocity_jumps():
    p = CraneParameters().with_geometry(20.0, 2.0)
    jumps_t, jumps_dv = [0.0, 3.7, 8.0], [2.0, -1.0, -1.0]
    t_out = np.linspace(0.0, 30.0, 301)
    y = fixedstep.integrate([p], [[0.01, 0.0, -0.02, 0.0]], t_out, jumps_t, jumps_dv)[0]
    ref = multibody.simulate_trolley(p, jumps_t, np.zeros(3), jumps_dv, t_end_s=30.0,
                                     y0=[0.01, 0.0, -0.02, 0.0], t_eval=t_out)
    # The phase error ω·t·(ωh)⁴/120 of RK4 at ω·h ≤ 0.06 on a 0.1 rad swing after 30 s: < 2e-6,
    # with outputs between step ends interpolated (cubic Hermite).
    np.testing.assert_allclose(y, ref.state, atol=2e-6)


def test_simulate_sweep_integrators_agree():
    base = CraneParameters()
    t, a = um_ei(0.15, 0.0, 0.05)
    rk4 = env.simulate_sweep(base, [15.0], [1.5, 3.0], t, a, progress=False)
    dop = env.simulate_sweep(base, [15.0], [1.5, 3.0], t, a, workers=1, progress=False,
                             integrator="dop853")
    for r, d in zip(rk4, dop):
        assert r["unshaped_pp_m"] == pytest.approx(d["unshaped_pp_m"], abs=1e-6)
        assert r["shaped_pp_m"] == pytest.approx(d["shaped_pp_m"], abs=1e-6)


def test_an_output_does_not_depend_on_the_other_output_instants():
    # The dense outputs of a step are interpolated all at once: each must be bit for bit the
    # value a lone output at that instant gets (same steps: the last instant fixes the end).
    ps = [CraneParameters(hoisting_length_m=L, offset_m=R) for L in (10.0, 30.0) for R in (1.3, 3.3)]
    y0 = np.zeros((4, 4))
    t_end = 12.0
    jt, dv = [0.0, 1.2, 5.0], [2.0, -1.0, -1.0]
    rng = np.random.default_rng(2)
    t_out = np.sort(np.concatenate([np.linspace(0.0, t_end, 2401), rng.uniform(0.0, t_end, 20), jt]))
    dense = fixedstep.integrate(ps, y0, t_out, jt, dv)
    for j in rng.choice(t_out.size - 1, 25, replace=False).tolist() + [0, 1]:
        alone = fixedstep.integrate(ps, y0, [t_out[j], t_end], jt, dv)
        assert np.array_equal(alone[:, 0], dense[:, j]), t_out[j]
    assert np.ptp(dense[:, :, 0]) > 0.01
