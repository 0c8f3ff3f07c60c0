"""control.kernels: the generated straight-line kernels do exactly what the textbook loops do (bit for bit)."""

from __future__ import annotations

import random

import numpy as np
import pytest

from mrairc_rt.control import kernels


def _iir_loop(b, a, xs):
    """Transposed direct-form II, the textbook loop."""
    n = len(a) - 1
    s = [0.0] * max(n, 1)
    out = []
    for x in xs:
        y = b[0] * x + s[0]
        for i in range(1, n):
            s[i - 1] = b[i] * x - a[i] * y + s[i]
        if n:
            s[n - 1] = b[n] * x - a[n] * y
        out.append(y)
    return out, s[:n]


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4, 5, 7])
def test_iir_kernel_equals_the_loop(order):
    rng = random.Random(order)
    b = [rng.uniform(-1, 1) for _ in range(order + 1)]
    a = [1.0] + [rng.uniform(-0.3, 0.3) for _ in range(order)]
    xs = [rng.uniform(-5, 5) for _ in range(500)]
    step, get, set_ = kernels.iir(tuple(b), tuple(a))
    mine = [step(x) for x in xs]
    ref, s = _iir_loop(b, a, xs)
    assert mine == ref  # exact
    assert get() == (s, ref[-1])
    set_([0.0] * order, 0.0)
    assert [step(x) for x in xs] == ref


def _bank_loop(lam, beta, alpha, ys, us):
    n = len(lam)
    z, J, C = [0j] * n, [0.0] * n, [0.0] * (n - 1)
    for y, u in zip(ys, us):
        e_prev = y - z[0].real
        J[0] += alpha * (e_prev * e_prev - J[0])
        z[0] = lam[0] * z[0] + beta[0] * u
        for i in range(1, n):
            e = y - z[i].real
            J[i] += alpha * (e * e - J[i])
            C[i - 1] += alpha * (e_prev * e - C[i - 1])
            z[i] = lam[i] * z[i] + beta[i] * u
            e_prev = e
    return z, J, C


@pytest.mark.parametrize("n", [2, 3, 17])
def test_bank_kernel_equals_the_loop(n):
    rng = np.random.default_rng(n)
    lam = [complex(0.99 * np.exp(1j * rng.uniform(0.01, 0.3))) for _ in range(n)]
    beta = [complex(rng.normal(), rng.normal()) for _ in range(n)]
    ys = rng.normal(size=800).tolist()
    us = rng.normal(size=800).tolist()
    step, get, set_ = kernels.bank(lam, beta, 0.01)
    for y, u in zip(ys, us):
        step(y, u)
    assert get() == _bank_loop(lam, beta, 0.01, ys, us)
    set_([0j] * n, [0.0] * n, [0.0] * (n - 1))
    assert get() == ([0j] * n, [0.0] * n, [0.0] * (n - 1))


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        kernels.iir((1.0, 2.0), (1.0,))
    with pytest.raises(ValueError):
        kernels.iir((1.0,), (2.0,))
    with pytest.raises(ValueError):
        kernels.bank([0.5j], [1.0], 0.1)
