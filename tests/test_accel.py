"""The one switch for the compiled cores (LOADER_PUREPYTHON) and the fallback where a core
was not built: every stage then runs its Python/numpy reference, and a missing core is
said once on stderr."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from agent import accel
from agent.estimates import load
from agent.events import fast
from agent.identifier import identify
from tests.conftest import profile_of, samples_of

_PROBE = textwrap.dedent("""
    import json, sys
    from agent import accel
    from agent.cycles import matcher
    from agent.estimates import load
    from agent.events import fast
    from agent.identifier import Identifier
    print(json.dumps({"pure": accel.PURE_PYTHON, "detector": fast.available(),
                      "matcher": matcher.available(), "load": load.available(),
                      "missing": accel.missing()}))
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
                   "missing": []}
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
    assert got["detector"] is got["matcher"] is got["load"] is False
    assert sorted(got["missing"]) == ["agent.cycles._fastmatch", "agent.estimates._fastload",
                                      "agent.events._fastdetect"]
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
        if load.available() else None
    monkeypatch.setattr(load, "_core", _Trap())
    from agent.cycles import matcher
    from agent.events import fast
    monkeypatch.setattr(matcher, "_core", _Trap())
    monkeypatch.setattr(fast, "_core", _Trap())
    got = identify(s, prof, compiled=False)
    assert any(c.load is not None for c in got)
    if want is not None:
        assert [(c.kind, c.start, c.end, c.events) for c in got] == \
            [(c.kind, c.start, c.end, c.events) for c in want]
        for a, b in zip(got, want, strict=True):
            assert a.load == pytest.approx(b.load, abs=1e-6) if a.load is not None \
                else b.load is None


# -- the seam: one table of event codes, named parameter structs ------------------------

def test_the_generated_header_is_what_seam_py_generates():
    """agent/accel/seam.h is generated from agent/accel/seam.py: edit seam.py and run
    ``python -m agent.accel.gen_header``, never the header."""
    from agent.accel import gen_header
    assert gen_header.HEADER.read_text() == gen_header.render()
    assert gen_header.main(["--check"]) == 0


def _built() -> list:
    import importlib
    out = []
    for module in accel.CORES.values():
        try:
            out.append(importlib.import_module(module))
        except ImportError:
            pass
    return out


@pytest.mark.skipif(not _built(), reason="no compiled core built")
@pytest.mark.parametrize("module", _built(), ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_each_built_core_was_compiled_from_this_seam(module):
    """The codes and the struct field order a core was compiled with are the Python
    ones: a header edited by hand, or a core not rebuilt after seam.py changed, fails."""
    from agent.accel import seam
    assert module.SEAM_EVENTS == seam.EVENT_LETTERS
    for cname, cls in seam.STRUCTS.items():
        assert getattr(module, cname.upper()) == seam.field_names(cls), cname


def test_one_event_code_table():
    """The detector's tie-break order, the codes the detector emits and the codes the
    matcher reads are one table."""
    from agent.accel import seam
    from agent.events.detector import LETTER_ORDER
    assert LETTER_ORDER == {x: i for i, x in enumerate(seam.EVENT_LETTERS)} == seam.CODE
    assert [len(x) for x in seam.EVENT_LETTERS] == [1] * 6 + [2]   # bf, the one pair, last


def test_the_structs_pack_in_field_order():
    from agent.accel import seam
    from shared.profile import IdentifierParams
    p = IdentifierParams()
    d = seam.DetectorParams.of(p, 0.25)
    packed = seam.pack(d)
    assert packed.dtype == np.float64 and packed.shape == (len(seam.field_names(type(d))),)
    assert packed[0] == 0.25 and packed[1] == p.standstill_speed
    assert packed[-1] == float(p.neutral_coasting)
    assert list(packed) == [float(getattr(d, f)) for f in seam.field_names(type(d))]


@pytest.mark.skipif(not fast.available(), reason="compiled detector not in use")
def test_a_struct_of_another_size_is_refused():
    from agent.events import _fastdetect
    with pytest.raises(ValueError, match="DetectorParams"):
        _fastdetect.new(np.zeros(14))


# -- the warning at install: a core that fails to build says so in one line -------------

def test_setup_py_says_in_one_line_when_a_core_is_not_built(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    from setuptools import Distribution, Extension
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("loader_setup", root / "setup.py")
    setup_py = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(setup_py)
    (tmp_path / "ok.c").write_text("#include <Python.h>\n"
                                   "static struct PyModuleDef m = {PyModuleDef_HEAD_INIT, "
                                   "\"ok\", NULL, -1, NULL};\n"
                                   "PyMODINIT_FUNC PyInit_ok(void) "
                                   "{ return PyModule_Create(&m); }\n")
    (tmp_path / "bad.c").write_text("this is not C\n")
    exts = [Extension("ok", [str(tmp_path / "ok.c")], optional=True),
            Extension("bad", [str(tmp_path / "bad.c")], optional=True),
            Extension("worse", [str(tmp_path / "bad.c")], optional=True)]
    dist = Distribution({"name": "probe", "ext_modules": exts,
                         "cmdclass": {"build_ext": setup_py.OptionalBuildExt}})
    cmd = dist.get_command_obj("build_ext")
    cmd.build_lib = str(tmp_path / "lib")
    cmd.build_temp = str(tmp_path / "tmp")
    cmd.ensure_finalized()
    cmd.run()
    err = capsys.readouterr().err
    said = [line for line in err.splitlines() if "compiled cores not built" in line]
    assert said == ["loader-agent: compiled cores not built: bad, worse; the Python "
                    "references will be used (the same results, slower)"]
