import numpy as np
import pytest

from fleetform.control.reference import DEFAULTS, ReferenceError, check_reference, evaluate

CASES = {
    "hold": {"x": 1.0, "y": -2.0},
    "goto": {"x0": 0.0, "y0": 0.0, "x": 3.0, "y": 1.0, "t0": 1.0, "duration": 4.0},
    "circle": {"cx": -2.0, "cy": 0.0, "radius": 2.0, "period": 20.0, "t0": 1.0},
    "figure8": {"cx": 0.0, "cy": 0.0, "size": 2.0, "period": 10.0, "t0": 1.0},
}


@pytest.mark.parametrize("kind", sorted(DEFAULTS))
def test_derivatives_match_finite_differences(kind):
    p = check_reference(kind, CASES[kind])
    h = 1e-5
    for t in np.linspace(1.2, 4.8, 7):
        r, rd, rdd = (np.array(v) for v in evaluate(kind, p, t))
        rp, rdp, _ = (np.array(v) for v in evaluate(kind, p, t + h))
        rm, rdm, _ = (np.array(v) for v in evaluate(kind, p, t - h))
        assert np.allclose((rp - rm) / (2 * h), rd, atol=1e-6)
        assert np.allclose((rdp - rdm) / (2 * h), rdd, atol=1e-5)


def test_circle_starts_at_its_start_point_and_holds_before():
    p = check_reference("circle", CASES["circle"])
    r0, v0, _ = evaluate("circle", p, 0.0)
    assert np.allclose(r0, [0.0, 0.0]) and np.allclose(v0, 0.0)
    r, _, _ = evaluate("circle", p, 11.0)  # half a period later: the far side
    assert np.allclose(r, [-4.0, 0.0], atol=1e-9)


def test_goto_ends_at_target():
    p = check_reference("goto", CASES["goto"])
    r, v, a = evaluate("goto", p, 100.0)
    assert np.allclose(r, [3.0, 1.0]) and np.allclose(v, 0) and np.allclose(a, 0)


def test_bad_references():
    with pytest.raises(ReferenceError, match="unknown reference"):
        check_reference("spiral", {})
    with pytest.raises(ReferenceError, match="no parameter 'speed'"):
        check_reference("circle", {"speed": 1.0})
    with pytest.raises(ReferenceError, match="period must be > 0"):
        check_reference("circle", {"period": 0.0})
    with pytest.raises(ReferenceError, match="radius must be > 0, got -1"):
        check_reference("circle", {"radius": -1.0})
    with pytest.raises(ReferenceError, match="size must be > 0, got 0"):
        check_reference("figure8", {"size": 0.0})
    with pytest.raises(ReferenceError, match="duration must be > 0"):
        check_reference("goto", {"duration": -2.0})
