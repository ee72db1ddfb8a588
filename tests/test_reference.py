"""Set-points (jaxslider/reference.py): derivatives against finite differences, Eq. 45 values,
and the s-curve's boundary conditions."""
import math

import numpy as np
import pytest

import jaxslider  # noqa: F401  (enables float64)
from jaxslider.reference import Reference

REFS = {
    "paper": Reference(),
    "sine": Reference(kind="sine", amplitude=0.7e-3, freq=3.0, offset=0.2e-3),
    "scurve": Reference(kind="scurve", distance=2e-3, move_time=0.5, start=0.1, offset=-0.3e-3),
}


def _sample(ref, t):
    return [np.asarray(a) for a in ref(np.asarray(t, dtype=np.float64))]


@pytest.mark.parametrize("kind", list(REFS))
def test_derivatives_match_finite_differences(kind):
    ref = REFS[kind]
    if kind == "scurve":  # strictly inside the move, away from the C3 joints at its ends
        t = np.linspace(ref.start + 0.01, ref.start + ref.move_time - 0.01, 97)
    else:
        t = np.linspace(0.0, 1.0, 101)
    h = 1e-5
    lo, mid, hi = _sample(ref, t - h), _sample(ref, t), _sample(ref, t + h)
    for j, name in enumerate(("dr", "ddr", "dddr")):
        fd = (hi[j] - lo[j]) / (2 * h)  # central difference of the lower derivative
        scale = np.max(np.abs(mid[j + 1]))
        assert scale > 0
        # truncation h^2/6 |next derivative| ~ 1e-10 * (2 pi f)^2 relative: 1e-7 is ample
        np.testing.assert_allclose(mid[j + 1], fd, rtol=0, atol=1e-7 * scale, err_msg=name)


def test_scurve_derivatives_zero_outside_the_move():
    ref = REFS["scurve"]
    t = np.concatenate([np.linspace(0.0, ref.start, 20), np.linspace(ref.start + ref.move_time, 2.0, 20)])
    r, dr, ddr, dddr = _sample(ref, t)
    assert np.all(dr == 0) and np.all(ddr == 0) and np.all(dddr == 0)
    # r itself is constant outside, so its finite difference is 0 too
    h = 1e-5
    tt = np.array([0.05, 0.9, 1.5])
    assert np.all(_sample(ref, tt + h)[0] == _sample(ref, tt - h)[0])


def test_paper_reference_eq45_values():
    ref = Reference()  # Eq. 45: r = 1 - cos(4 pi t) [mm]
    r, dr, ddr, dddr = _sample(ref, [0.0, 0.125, 0.25, 0.5])
    np.testing.assert_allclose(r, [0.0, 1e-3, 2e-3, 0.0], rtol=0, atol=1e-15)
    assert dr[0] == 0.0 and abs(dr[2]) < 1e-15
    t = np.linspace(0, 2, 401)
    np.testing.assert_allclose(_sample(ref, t)[0], 1e-3 * (1 - np.cos(4 * np.pi * t)), rtol=0, atol=1e-16)
    # the paper's 2 Hz, 1 mm-amplitude raised cosine
    assert ref.freq == 2.0 and ref.amplitude == 1e-3


def test_scurve_rest_to_rest_and_distance():
    ref = REFS["scurve"]
    t0, t1 = ref.start, ref.start + ref.move_time
    r, dr, ddr, dddr = _sample(ref, [0.0, t0, t1, t1 + 1.0])
    np.testing.assert_allclose(r, [ref.offset, ref.offset, ref.offset + ref.distance, ref.offset + ref.distance],
                               rtol=0, atol=1e-16)
    for a in (dr, ddr, dddr):
        np.testing.assert_allclose(a, 0.0, atol=1e-15)
    # just inside the ends the profile leaves rest smoothly: 35 D (dt/T)^4 (septic's leading term)
    eps = 1e-3
    r_in = _sample(ref, [t0 + eps, t1 - eps])[0]
    expected = 35 * ref.distance * (eps / ref.move_time) ** 4
    assert r_in[0] - ref.offset == pytest.approx(expected, rel=1e-2)
    assert ref.offset + ref.distance - r_in[1] == pytest.approx(expected, rel=1e-2)
    # monotone, reaches `distance`, half way at mid-move (the septic is point-symmetric)
    t = np.linspace(0, 1.0, 2001)
    rr = _sample(ref, t)[0]
    assert np.all(np.diff(rr) >= -1e-18)
    assert rr.max() == pytest.approx(ref.offset + ref.distance, abs=1e-16)
    assert _sample(ref, [t0 + ref.move_time / 2])[0][0] == pytest.approx(ref.offset + ref.distance / 2, abs=1e-16)
    # peak speed of the septic: D/T * p'(1/2) = D/T * 35/16
    assert np.max(_sample(ref, t)[1]) == pytest.approx(ref.distance / ref.move_time * 35 / 16, rel=1e-5)


def test_sine_closed_form():
    ref = REFS["sine"]
    t = np.linspace(0, 1, 301)
    w = 2 * math.pi * ref.freq
    r, dr, ddr, dddr = _sample(ref, t)
    np.testing.assert_allclose(r, ref.offset + ref.amplitude * np.sin(w * t), rtol=0, atol=1e-16)
    np.testing.assert_allclose(dr, ref.amplitude * w * np.cos(w * t), rtol=0, atol=1e-14)


@pytest.mark.parametrize("kwargs", [dict(kind="ramp"), dict(kind="scurve", move_time=0.0), dict(kind="sine", freq=-1.0)])
def test_bad_reference_refused(kwargs):
    with pytest.raises(ValueError):
        Reference(**kwargs)
