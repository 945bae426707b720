"""Every shaper kind satisfies its own constraint equations, checked by evaluating V directly
(independently of the solver's residuals), against closed forms and the paper's tables."""

from __future__ import annotations

import numpy as np
import pytest

from shapegen.shaping import shapers
from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.document import load_shaper

ZETAS = [0.0, 0.03, 0.1, 0.2]
FREQS = [0.116, 0.507, 2.0]


def v(t, a, f, z):
    return float(residual_vibration(t, a, f, z))


def dv_df(t, a, f, z, rel=1e-6):
    h = rel * f
    return (v(t, a, f + h, z) - v(t, a, f - h, z)) / (2 * h)


def local_extrema(t, a, f0, z, lo=0.3, hi=2.2, n=40001):
    f = np.linspace(lo * f0, hi * f0, n)
    vv = residual_vibration(t, a, f, z)
    i = np.arange(1, n - 1)
    mx = i[(vv[i] >= vv[i - 1]) & (vv[i] > vv[i + 1])]
    mn = i[(vv[i] <= vv[i - 1]) & (vv[i] < vv[i + 1])]
    return f[mx], vv[mx], f[mn], vv[mn]


def common_checks(kind, t, a):
    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0), "times must increase"
    assert a.sum() == pytest.approx(1.0, abs=1e-12)
    if kind.startswith("um-"):
        np.testing.assert_allclose(np.abs(a), 1.0, atol=0)
        levels = np.cumsum(a)
        assert set(np.round(levels, 12)) <= {0.0, 1.0}
    else:
        assert np.all(a > 0)


@pytest.mark.parametrize("z", ZETAS)
@pytest.mark.parametrize("f0", FREQS)
@pytest.mark.parametrize("kind", ["zv", "um-zv"])
def test_zero_vibration_kinds(kind, f0, z):
    t, a = shapers.design_shaper(kind, f0, z)
    common_checks(kind, t, a)
    assert v(t, a, f0, z) < 1e-9


@pytest.mark.parametrize("z", ZETAS)
@pytest.mark.parametrize("f0", FREQS)
@pytest.mark.parametrize("kind", ["zvd", "um-zvd"])
def test_zvd_kinds_have_a_double_zero(kind, f0, z):
    t, a = shapers.design_shaper(kind, f0, z)
    common_checks(kind, t, a)
    assert v(t, a, f0, z) < 1e-9
    # A double zero: V grows quadratically, so V(f(1±ε)) = O(ε²), not O(ε).
    eps = 1e-3
    assert v(t, a, f0 * (1 + eps), z) < 50 * eps ** 2
    assert v(t, a, f0 * (1 - eps), z) < 50 * eps ** 2


@pytest.mark.parametrize("vtol", [0.02, 0.05, 0.1])
@pytest.mark.parametrize("z", ZETAS)
@pytest.mark.parametrize("kind", ["ei", "um-ei"])
def test_ei_kinds_hump_at_design_frequency(kind, z, vtol):
    f0 = 0.507
    t, a = shapers.design_shaper(kind, f0, z, vtol)
    common_checks(kind, t, a)
    assert v(t, a, f0, z) == pytest.approx(vtol, abs=1e-9)
    assert abs(dv_df(t, a, f0, z)) * f0 < 1e-6            # top of the hump: dV/df = 0
    mx_f, mx_v, mn_f, mn_v = local_extrema(t, a, f0, z)
    k = np.argmin(np.abs(mx_f - f0))
    assert mx_f[k] == pytest.approx(f0, rel=1e-3)           # ... and it is a maximum
    zeros = mn_f[mn_v < 2e-3]                                # grid minima that are zeros
    below, above = zeros[zeros < f0], zeros[zeros > f0]
    assert below.size and above.size                         # a zero either side
    lo, hi = below[-1], above[0]
    f = np.linspace(lo, hi, 4001)
    assert residual_vibration(t, a, f, z).max() <= vtol + 1e-9


@pytest.mark.parametrize("vtol", [0.02, 0.05, 0.1])
@pytest.mark.parametrize("z", [0.0, 0.03, 0.1])
@pytest.mark.parametrize("kind", ["2ei", "um-2ei"])
def test_two_hump_kinds(kind, z, vtol):
    f0 = 0.116
    t, a = shapers.design_shaper(kind, f0, z, vtol)
    common_checks(kind, t, a)
    assert v(t, a, f0, z) < 1e-9                             # zero at the design frequency
    mx_f, mx_v, mn_f, mn_v = local_extrema(t, a, f0, z)
    lo_h, hi_h = mx_f[mx_f < f0][-1], mx_f[mx_f > f0][0]
    for fh in (lo_h, hi_h):                                  # two humps of height Vtol
        assert v(t, a, fh, z) == pytest.approx(vtol, abs=1e-6)
    lo, hi = mn_f[mn_f < lo_h][-1], mn_f[mn_f > hi_h][0]
    assert residual_vibration(t, a, np.linspace(lo, hi, 4001), z).max() <= vtol + 1e-7


def test_closed_forms_undamped():
    """Literature values: UM-ZV 0, T/6, T/3; ZV/ZVD; Singhose's EI [(1+V)/4, (1−V)/2, (1+V)/4]."""
    f0 = 0.8
    t, a = shapers.um_zv(f0)
    np.testing.assert_allclose(t * f0, [0, 1 / 6, 1 / 3], atol=1e-10)
    t, a = shapers.ei(f0, 0.0, 0.05)
    np.testing.assert_allclose(t * f0, [0, 0.5, 1.0], atol=1e-9)
    np.testing.assert_allclose(a, [1.05 / 4, 0.95 / 2, 1.05 / 4], atol=1e-9)
    t, a = shapers.zvd(f0, 0.0)
    np.testing.assert_allclose(a, [0.25, 0.5, 0.25])
    np.testing.assert_allclose(t * f0, [0, 0.5, 1.0])


def test_damped_zv_closed_form():
    z, f0 = 0.1, 0.5
    k = np.exp(-z * np.pi / np.sqrt(1 - z * z))
    t, a = shapers.zv(f0, z)
    np.testing.assert_allclose(a, [1 / (1 + k), k / (1 + k)])
    assert t[1] == pytest.approx(0.5 / (f0 * np.sqrt(1 - z * z)))


@pytest.mark.parametrize("name,f0", [("um_ei_low_0.1160hz.csv", 0.1160),
                                     ("um_ei_high_0.5070hz.csv", 0.5070)])
def test_paper_um_ei_is_the_5_percent_design(reference_dir, name, f0):
    tp, ap, _ = load_shaper(reference_dir / name)
    t, a = shapers.um_ei(f0, 0.0, 0.05)
    np.testing.assert_array_equal(a, ap)
    assert np.max(np.abs(t - tp)) * f0 < 0.002        # within 0.002 of a period
    # and 5 % is the tolerance that fits best among neighbouring ones
    errs = {vt: np.max(np.abs(shapers.um_ei(f0, 0.0, vt)[0] - tp)) for vt in (0.03, 0.05, 0.07)}
    assert min(errs, key=errs.get) == 0.05


def test_scale_invariance():
    """Times scale as 1/f: the design in periods does not depend on f."""
    t1, _ = shapers.um_ei(0.1, 0.05)
    t2, _ = shapers.um_ei(1.0, 0.05)
    np.testing.assert_allclose(t1 * 0.1, t2 * 1.0, rtol=1e-12)


def test_analytic_jacobian_matches_finite_differences():
    zeta, vtol = 0.07, 0.05
    for kind in ("um-ei", "um-2ei", "ei", "2ei", "um-zvd"):
        system = shapers._SYSTEMS[kind](zeta, vtol)
        x = shapers._seed_vector(kind, zeta, vtol) * (1 + 0.01 * np.cos(np.arange(1, 20)))[
            :len(shapers._seed_vector(kind, zeta, vtol))]
        f, j = system.residual(x)
        h = 1e-7
        num = np.empty_like(j)
        for k in range(x.size):
            xp, xm = x.copy(), x.copy()
            xp[k] += h
            xm[k] -= h
            num[:, k] = (system.residual(xp)[0] - system.residual(xm)[0]) / (2 * h)
        np.testing.assert_allclose(j, num, rtol=1e-5, atol=1e-6, err_msg=kind)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_frequency(bad):
    from shapegen.errors import UserError
    with pytest.raises(UserError, match="^frequency_hz"):
        shapers.um_ei(bad)


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_bad_damping(bad):
    from shapegen.errors import UserError
    with pytest.raises(UserError, match="^damping"):
        shapers.um_zv(1.0, bad)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.2, float("nan")])
def test_bad_vtol(bad):
    from shapegen.errors import UserError
    with pytest.raises(UserError, match="^vtol"):
        shapers.um_ei(1.0, 0.0, bad)


@pytest.mark.parametrize("vtol", [0.05, 0.2])
@pytest.mark.parametrize("z", [0.3, 0.5, 0.7])
@pytest.mark.parametrize("kind", ["ei", "2ei", "um-zv", "um-zvd", "um-ei", "um-2ei"])
def test_heavy_damping_either_exact_or_refused(kind, z, vtol):
    """Far from the seeds a design may not exist on the branch; the solver must then refuse
    with a one-line UserError, never return something that violates the kind's equations."""
    from shapegen.errors import UserError
    f0 = 0.3
    try:
        t, a = shapers.design_shaper(kind, f0, z, vtol)
    except UserError as exc:
        assert "damping" in exc.param and str(exc).startswith("damping")
        return
    common_checks(kind, t, a)
    if kind in ("ei", "um-ei"):
        assert v(t, a, f0, z) == pytest.approx(vtol, abs=1e-8)
        assert abs(dv_df(t, a, f0, z)) * f0 < 1e-5
    else:
        assert v(t, a, f0, z) < 1e-8
