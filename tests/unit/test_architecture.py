"""The codebase's structural rules, checked on the source (ast), not by convention:

* ``hal`` never imports ``mrairc_rt``; the control maths and the plant models never import ``hal``;
* code marked "RT path" (its docstring says so) imports nothing, uses no numpy, pydantic or logging, and
  allocates nothing per tick that a reviewer can see: no list/dict/set displays or comprehensions, no
  generators, lambdas or f-strings (an f-string is allowed where a fault is being raised or handled), no
  calls of allocating builtins;
* the functions the 10 kHz cycle runs are all marked.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN_NAMES = {"np", "numpy", "pydantic", "logging", "log", "logger"}
ALLOCATING_CALLS = {"list", "dict", "set", "sorted", "tuple", "str", "format", "print", "open", "repr", "frozenset",
                    "bytearray", "bytes", "enumerate", "zip", "map", "filter"}
#: marked RT path but not run every tick, with the reason
NOT_EVERY_TICK = {"LoadBank.estimate": "every decide_every ticks (5 ms): builds the n-1 pair fits"}
#: what the cycle runs per tick (class.function or module:function), each must be marked
MUST_BE_MARKED = {
    "mrairc_rt/service/cycle.py": {"Cycle._make_tick.tick", "Cycle._stop_step"},
    "mrairc_rt/service/player.py": {"Player.next"},
    "mrairc_rt/service/faults.py": {"FaultMonitor.check_pre", "FaultMonitor.check_post"},
    "mrairc_rt/service/clock.py": {"DeadlineClock.wait", "DeadlineClock.overrun"},
    "mrairc_rt/service/timing.py": {"TimingStats.record_tick", "TimingStats.record_overrun",
                                    "TimingStats.record_work"},
    "mrairc_rt/control/irc.py": {"Irc.update", "Irc._project"},
    "mrairc_rt/control/laws/mit.py": {"Mrairc.update"},
    "mrairc_rt/control/laws/mmst.py": {"Mmst.update", "LoadBank.__init__.step"},
    "mrairc_rt/control/trajectory.py": {"_value_fn.value"},
    "mrairc_rt/plant/emulator.py": {"PiezoStage.step", "PiezoStage.measure"},
    "hal/drivers/sil.py": {"SilStage.read", "SilStage.write"},
    "hal/drivers/dspace.py": {"DspaceDriver.read", "DspaceDriver.write", "EmulatedBoard.read_adc_code",
                              "EmulatedBoard.write_dac_code", "ShmBoard.read_adc_code", "ShmBoard.write_dac_code"},
    "hal/inject.py": {"Injector._m_arm", "Injector._m_nan", "Injector._m_stuck", "Injector._m_clip",
                      "Injector._m_dropout", "Injector._m_noise", "Injector._s_disconnect"},
    "hal/shm.py": {"BoardEmulator.wake"},
    "hal/converters.py": {"ConverterChain.clamp_u_v"},
}


def _files(*dirs: str):
    for d in dirs:
        yield from sorted((ROOT / d).rglob("*.py"))


def _imports(tree: ast.AST):
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            yield from (a.name for a in n.names)
        elif isinstance(n, ast.ImportFrom) and n.module:
            yield n.module


@pytest.mark.parametrize("layer,forbidden", [(("hal",), "mrairc_rt"),
                                             (("mrairc_rt/control", "mrairc_rt/plant"), "hal")])
def test_layers(layer, forbidden):
    bad = [(str(p.relative_to(ROOT)), m) for p in _files(*layer) for m in _imports(ast.parse(p.read_text()))
           if m == forbidden or m.startswith(forbidden + ".")]
    assert not bad, bad


def _functions(tree: ast.AST):
    """(qualified name, node) of every function, nested ones included."""
    out = []

    def visit(node, prefix):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)):
                q = f"{prefix}{ch.name}"
                out.append((q, ch))
                visit(ch, q + ".")
            elif isinstance(ch, ast.ClassDef):
                visit(ch, f"{prefix}{ch.name}.")
            else:
                visit(ch, prefix)

    visit(tree, "")
    return out


def _rt_marked(fn) -> bool:
    doc = ast.get_docstring(fn) or ""
    return doc.startswith("RT path")


def _violations(fn) -> list[str]:
    bad = []
    excused: set[int] = set()  # nodes inside raise statements or except handlers (the fault path)
    for n in ast.walk(fn):
        if isinstance(n, (ast.Raise, ast.ExceptHandler)):
            excused.update(id(m) for m in ast.walk(n))
    body = fn.body[1:] if ast.get_docstring(fn) else fn.body
    for stmt in body:
        for n in ast.walk(stmt):
            if isinstance(n, (ast.FunctionDef, ast.Lambda)) and n is not fn:
                bad.append(f"nested function/lambda at line {n.lineno}")
            if id(n) in excused:
                continue
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                bad.append(f"import at line {n.lineno}")
            elif isinstance(n, ast.Name) and n.id in FORBIDDEN_NAMES:
                bad.append(f"uses {n.id} at line {n.lineno}")
            elif isinstance(n, (ast.List, ast.Dict, ast.Set, ast.ListComp, ast.DictComp, ast.SetComp,
                                ast.GeneratorExp, ast.JoinedStr)):
                bad.append(f"{type(n).__name__} at line {n.lineno}")
            elif isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in ALLOCATING_CALLS:
                bad.append(f"calls {n.func.id}() at line {n.lineno}")
    return bad


def _all_rt():
    for p in _files("mrairc_rt", "hal"):
        rel = str(p.relative_to(ROOT))
        for q, fn in _functions(ast.parse(p.read_text())):
            if _rt_marked(fn):
                yield rel, q, fn


def test_rt_path_code_allocates_nothing_visible():
    found = list(_all_rt())
    assert len(found) >= 25, [q for _, q, _ in found]
    bad = {f"{rel}:{q}": v for rel, q, fn in found if q not in NOT_EVERY_TICK and (v := _violations(fn))}
    assert not bad, bad


def test_the_cycles_functions_are_marked():
    marked = {(rel, q) for rel, q, _ in _all_rt()}
    missing = [(rel, q) for rel, names in MUST_BE_MARKED.items() for q in names if (rel, q) not in marked]
    assert not missing, missing


def test_the_rule_catches_a_violation():
    src = 'def f(x):\n    """RT path."""\n    import numpy as np\n    return [np.sin(v) for v in x], f"{x}"\n'
    (q, fn), = _functions(ast.parse(src))
    v = _violations(fn)
    assert any("import" in s for s in v) and any("ListComp" in s for s in v) and any("JoinedStr" in s for s in v)
    ok = 'def g(x):\n    """RT path."""\n    if x != x:\n        raise ValueError(f"bad {x}")\n    return x, 2.0\n'
    (q, fn), = _functions(ast.parse(ok))
    assert _violations(fn) == []
