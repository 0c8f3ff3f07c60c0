"""Unit tests of mrairc_rt/control/lti.py: the fixed-gain loop as an LTI system. Checked against the transfer
function of control/discrete.py (poles) and against the loop of Irc.update / SilStage.write re-simulated here
sample by sample in plain Python (responses)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrairc_rt.control import lti
from mrairc_rt.control.design import design_irc
from mrairc_rt.control.discrete import closed_loop_poles
from mrairc_rt.plant.models import EQ1, SecondOrderModel, zoh_second_order

TS = 1e-4
D = design_irc(EQ1).d
HEAVY = SecondOrderModel(sigma2=EQ1.dc_gain * 620.0**2, xi=0.5, wn_rad_s=620.0)


def _zoh(g: SecondOrderModel):
    return zoh_second_order(g.sigma2, 2 * g.xi * g.wn_rad_s, g.wn_rad_s**2, TS)


def _mode(f_hz, xi=0.02, gain=0.02):
    w = 2 * math.pi * f_hz
    return zoh_second_order(gain * w * w, 2 * xi * w, w * w, TS)


def _by_hand(modes, d, kd, kt, r, x0, u0, yt0, delay):
    """Irc.update and SilStage.write (no clamping), tick by tick, in plain floats."""
    x = [list(m) for m in x0]
    u_prev, yt, pending = u0, yt0, u0
    ys, us = [], []
    for rk in r:
        y = sum(m[0] for m in x)
        yt = yt + TS * kt * (rk - y)
        u = u_prev + TS * kd * (yt + y + d * u_prev)
        applied = pending if delay == 1 else u
        for m, (a11, a12, a21, a22, b1, b2) in zip(x, modes):
            m[0], m[1] = a11 * m[0] + a12 * m[1] + b1 * applied, a21 * m[0] + a22 * m[1] + b2 * applied
        pending, u_prev = u, u
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("g,kd,kt", [(EQ1, 1074.0, 258.0), (EQ1, 2500.0, 120.0), (HEAVY, 7000.0, 180.0),
                                     (HEAVY, 400.0, 600.0)])
def test_poles_are_the_transfer_function_poles(g, kd, kt, delay):
    loop = lti.closed_loop(np.array([[_zoh(g)]]), D, kd, kt, TS, delay)
    p = lti.poles(loop)[0]
    q = closed_loop_poles(g, D, kd, kt, TS, delay)
    q = q[np.abs(q) > 1e-12]  # the transfer function may carry a cancelled pole at z = 0
    key = lambda z: (round(z.real, 7), round(z.imag, 7))  # noqa: E731
    assert len(p) == len(q)
    np.testing.assert_allclose(sorted(p, key=key), sorted(q, key=key), atol=1e-9)


@pytest.mark.parametrize("delay", [0, 1])
def test_response_equals_the_loop_simulated_by_hand(delay):
    r = np.random.default_rng(5)
    n = 3000
    ref = 10.0 + np.concatenate([np.zeros(300), np.cumsum(r.uniform(-1e-3, 1e-3, n - 300))])
    cases = [([_zoh(EQ1)], 1074.0, 258.0), ([_zoh(HEAVY)], 6000.0, 190.0),
             ([_zoh(EQ1), _mode(1200.0)], 900.0, 250.0), ([_zoh(HEAVY), _mode(950.0), _mode(1400.0, 0.05)], 3000, 200)]
    for modes, kd, kt in cases:
        u0 = 14.0
        x0 = [(u0 * 0.7161, 0.0)] + [(0.01 * u0, 0.0)] * (len(modes) - 1)  # not an equilibrium: a free response
        yt0 = -(sum(x[0] for x in x0) + D * u0)
        loop = lti.closed_loop(np.array([modes]), D, kd, kt, TS, delay)
        s0 = np.array([[v for xm in x0 for v in xm] + [u0, yt0]])
        out = lti.response(loop, s0, ref)[0]
        y, u = _by_hand(modes, D, kd, kt, ref, x0, u0, yt0, delay)
        np.testing.assert_allclose(out[0], y, rtol=0, atol=1e-11)
        np.testing.assert_allclose(out[1], u, rtol=0, atol=1e-9)


def test_batch_of_mixed_candidates_and_skip():
    ref = np.concatenate([np.full(200, 5.0), 5.0 + 0.001 * np.arange(800)])
    modes = np.array([[_zoh(EQ1)], [_zoh(HEAVY)], [_zoh(EQ1)]])
    kd, kt = np.array([1074.0, 5000.0, 1500.0]), np.array([258.0, 170.0, 100.0])
    loop = lti.closed_loop(modes, D, kd, kt, TS, 1)
    s0 = np.array([[5.0, 0.0, 5.0 / 0.7161, -(5.0 + D * 5.0 / 0.7161)]] * 3)
    out = lti.response(loop, s0, ref, skip=np.array([False, True, False]))
    assert np.all(np.isnan(out[1]))
    for i in (0, 2):
        g = EQ1
        y, u = _by_hand([_zoh(g)], D, kd[i], kt[i], ref, [(5.0, 0.0)], 5.0 / 0.7161, -(5.0 + D * 5.0 / 0.7161), 1)
        np.testing.assert_allclose(out[i, 0], y, atol=1e-11)


def test_ill_conditioned_modes_fall_back_to_the_recursion():
    # a defective state matrix (a Jordan block): no eigenvector basis, the exact recursion runs instead
    a = np.array([[[0.9, 1.0, 0.0, 0.0], [0.0, 0.9, 0.0, 0.0], [0.0, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 0.2]]])
    b = np.array([[0.0, 1.0, 1.0, 1.0]])
    c = np.array([[[1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]])
    loop = lti.LoopSS(a, b, c, np.array([[0.0, 0.5]]))
    r = np.sin(np.arange(50) / 5.0)
    s0 = np.array([[1.0, -1.0, 0.5, 0.0]])
    out = lti.response(loop, s0, r)[0]
    s = s0[0].copy()
    for k in range(len(r)):
        assert out[0, k] == pytest.approx(c[0, 0] @ s, abs=1e-12)
        assert out[1, k] == pytest.approx(c[0, 1] @ s + 0.5 * r[k], abs=1e-12)
        s = a[0] @ s + b[0] * r[k]


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="zoh"):
        lti.closed_loop(np.zeros((2, 6)), D, 1.0, 1.0, TS)
    with pytest.raises(ValueError, match="delay"):
        lti.closed_loop(np.array([[_zoh(EQ1)]]), D, 1.0, 1.0, TS, 2)
