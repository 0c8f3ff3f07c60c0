"""RT kernels specialised at configure time: straight-line Python for a fixed filter order or bank size.

A loop over coefficients costs CPython more than the arithmetic (index arithmetic, list subscripts, the loop
itself); for a filter whose order is known at configure time the same operations written out, with the
state in closure cells and the coefficients as default arguments (fast locals), run about twice as fast.
The kernels here are generated once from a template and perform exactly the floating-point operations, in
the same order, of the textbook loops they replace (``tests/unit/control/test_kernels.py`` checks them
bit for bit against those loops). Nothing is generated per tick.

* ``iir(b, a)``: a transposed direct-form II filter step ``x -> y`` with ``get() -> (s, y)`` and
  ``set(s, y)`` for its state;
* ``bank(lam, beta, alpha)``: the MMST load bank's scoring step ``(y, u) -> None`` over N complex modal
  predictors (``z <- lam z + beta u``, ``e = y - Re z``, ``J <- J + alpha (e^2 - J)``,
  ``C <- C + alpha (e_i e_(i+1) - C)``) with ``get() -> (z, J, C)`` and ``set(z, J, C)``.
"""

from __future__ import annotations


def _compile(src: str, name: str, **consts):
    ns: dict = {}
    exec(compile(src, f"<mrairc_rt.control.kernels.{name}>", "exec"), ns)  # noqa: S102 - our own template
    return ns["make"](**consts)


def iir(b: tuple[float, ...], a: tuple[float, ...]):
    """Kernel of a TDF-II filter with ``a[0] == 1`` and ``len(b) == len(a)`` (order ``n = len(a) - 1``; order 0
    is a static gain). Returns ``(step, get, set)``; ``step`` is RT path."""
    n = len(a) - 1
    if len(b) != len(a) or n < 0 or a[0] != 1.0:
        raise ValueError("need len(b) == len(a) >= 1 and a[0] == 1")
    if n == 0:
        return _compile("def make(b0):\n    y_last = 0.0\n    def step(x, b0=b0):\n        nonlocal y_last\n"
                        "        y_last = b0 * x\n        return y_last\n    def get():\n        return [], y_last\n"
                        "    def set(state, y):\n        nonlocal y_last\n        y_last = y\n"
                        "    return step, get, set\n", "gain", b0=float(b[0]))
    s = [f"s{i}" for i in range(n)]
    cells = ", ".join(s + ["y_last"])
    lines = [f"def make({', '.join(f'b{i}' for i in range(n + 1))}, {', '.join(f'a{i}' for i in range(1, n + 1))}):",
             f"    {', '.join(s)} = {', '.join('0.0' for _ in s)}",
             "    y_last = 0.0",
             f"    def step(x, b0=b0, {', '.join(f'b{i}=b{i}, a{i}=a{i}' for i in range(1, n + 1))}):",
             '        """RT path."""',
             f"        nonlocal {cells}",
             "        y = b0 * x + s0"]
    lines += [f"        s{i - 1} = b{i} * x - a{i} * y + s{i}" for i in range(1, n)]
    lines += [f"        s{n - 1} = b{n} * x - a{n} * y",
              "        y_last = y",
              "        return y",
              "    def get():",
              f"        return [{', '.join(s)}], y_last",
              "    def set(state, y):",
              f"        nonlocal {cells}",
              f"        {', '.join(s)}{',' if n == 1 else ''} = state",
              "        y_last = y",
              "    return step, get, set"]
    consts = {f"b{i}": float(b[i]) for i in range(n + 1)}
    consts.update({f"a{i}": float(a[i]) for i in range(1, n + 1)})
    return _compile("\n".join(lines) + "\n", f"iir{n}", **consts)


def bank(lam: list[complex], beta: list[complex], alpha: float):
    """Kernel of the MMST bank's scoring step for ``len(lam) >= 2`` models. Returns ``(step, get, set)``;
    ``step(y, u)`` is RT path: it scores this sample's predictions against ``y``, then advances every
    predictor with the drive ``u`` applied over the next sample."""
    n = len(lam)
    if n < 2 or len(beta) != n:
        raise ValueError("need at least two models, one beta per lam")
    z = [f"z{i}" for i in range(n)]
    J = [f"J{i}" for i in range(n)]
    C = [f"C{i}" for i in range(n - 1)]
    cells = ", ".join(z + J + C)
    consts = {f"l{i}": complex(lam[i]) for i in range(n)}
    consts.update({f"b{i}": complex(beta[i]) for i in range(n)})
    consts["al"] = float(alpha)
    args = ", ".join(consts)
    lines = [f"def make({args}):",
             f"    {', '.join(z)} = {', '.join('0j' for _ in z)}",
             f"    {', '.join(J + C)} = {', '.join('0.0' for _ in J + C)}",
             f"    def step(y, u, {', '.join(f'{k}={k}' for k in consts)}):",
             '        """RT path."""',
             f"        nonlocal {cells}",
             "        ep = y - z0.real",
             "        J0 += al * (ep * ep - J0)",
             "        z0 = l0 * z0 + b0 * u"]
    for i in range(1, n):
        lines += [f"        e = y - z{i}.real",
                  f"        J{i} += al * (e * e - J{i})",
                  f"        C{i - 1} += al * (ep * e - C{i - 1})",
                  f"        z{i} = l{i} * z{i} + b{i} * u"]
        if i < n - 1:
            lines.append("        ep = e")
    lines += ["    def get():",
              f"        return [{', '.join(z)}], [{', '.join(J)}], [{', '.join(C)}]",
              "    def set(zs, js, cs):",
              f"        nonlocal {cells}",
              f"        {', '.join(z)} = zs",
              f"        {', '.join(J)} = js",
              f"        {', '.join(C)}{',' if n == 2 else ''} = cs",
              "    return step, get, set"]
    return _compile("\n".join(lines) + "\n", f"bank{n}", **consts)
