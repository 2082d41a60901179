"""The one switch for the compiled cores (LOADER_PUREPYTHON) and the fallback where a core
was not built: every stage then runs its Python/numpy reference, and a missing core is
said once on stderr."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from agent import accel
from agent.estimates import load
from agent.identifier import identify
from tests.conftest import profile_of, samples_of

_PROBE = textwrap.dedent("""
    import json, sys
    from agent import accel, operators
    from agent.cycles import matcher
    from agent.estimates import load
    from agent.events import fast
    from agent.identifier import Identifier
    print(json.dumps({"pure": accel.PURE_PYTHON, "detector": fast.available(),
                      "matcher": matcher._fm is not None, "load": load._fast is not None,
                      "operators": operators._c is not None, "missing": accel.missing()}))
""")

#: makes the compiled cores unimportable, as on a machine without a C compiler
_NOT_BUILT = textwrap.dedent("""
    import sys
    class _Block:
        def find_spec(self, name, path=None, target=None):
            if name.rsplit(".", 1)[-1] in ("_fastdetect", "_fastmatch", "_fastload"):
                raise ImportError(name)
            return None
    sys.meta_path.insert(0, _Block())
""")


def _run(code: str, **env) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k != "LOADER_PUREPYTHON"}
    e.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=e, timeout=120, check=True)


def test_the_switch_puts_every_stage_on_its_reference():
    import json
    r = _run(_PROBE, LOADER_PUREPYTHON="1")
    got = json.loads(r.stdout)
    assert got == {"pure": True, "detector": False, "matcher": False, "load": False,
                   "operators": False, "missing": []}
    assert r.stderr == ""          # chosen on purpose: nothing to say
    for off in ("0", ""):
        got = json.loads(_run(_PROBE, LOADER_PUREPYTHON=off).stdout)
        assert got["pure"] is False


def test_a_core_that_was_not_built_is_said_once_on_stderr(short_sim, tmp_path):
    import json
    code = _NOT_BUILT + _PROBE + textwrap.dedent("""
        from agent.simulate.generate import Scenario, simulate
        from tests.conftest import profile_of, samples_of
        from agent.identifier import identify
        sim = simulate(Scenario("s", duration=300, seed=5))
        print(len(identify(samples_of(sim), profile_of(sim))))
    """)
    r = _run(code)
    out = r.stdout.splitlines()
    got = json.loads(out[0])
    assert got["detector"] is got["matcher"] is got["load"] is got["operators"] is False
    assert sorted(got["missing"]) == ["agent.cycles._fastmatch", "agent.estimates._fastload",
                                      "agent.events._fastdetect", "agent.events._fastdetect"]
    assert int(out[1]) > 0         # and the identifier works on its references
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "not built" in lines[0] and "LOADER_PUREPYTHON" in lines[0]


class _Trap:
    """Stands in for a compiled core: any use of it fails the test."""

    def __getattr__(self, name):
        raise AssertionError(f"the compiled core was used ({name}) with compiled=False")


def test_compiled_false_runs_no_compiled_code(short_sim, monkeypatch):
    """``compiled=False`` is the reference in every stage, the load estimator's filter,
    window choice and standby quantile included (it ran C there before)."""
    prof, s = profile_of(short_sim), samples_of(short_sim)
    want = identify(s, prof, compiled=None if accel.PURE_PYTHON else True) \
        if load._fast is not None else None
    monkeypatch.setattr(load, "_fast", _Trap())
    from agent.cycles import matcher
    from agent.events import fast
    monkeypatch.setattr(matcher, "_fm", _Trap())
    monkeypatch.setattr(fast, "_c", _Trap())
    got = identify(s, prof, compiled=False)
    assert any(c.load is not None for c in got)
    if want is not None:
        assert [(c.kind, c.start, c.end, c.events) for c in got] == \
            [(c.kind, c.start, c.end, c.events) for c in want]
        for a, b in zip(got, want, strict=True):
            assert a.load == pytest.approx(b.load, abs=1e-6) if a.load is not None \
                else b.load is None
