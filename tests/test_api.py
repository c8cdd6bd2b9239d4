"""Conventions every public name keeps (in the spirit of dm_pix's api_test)."""

import inspect
import subprocess
import sys

import ssfx


def _public():
    for name in dir(ssfx):
        if name.startswith("_"):
            continue
        obj = getattr(ssfx, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield name, obj


def test_public_names_come_from_private_modules_and_are_documented():
    names = dict(_public())
    assert {"Camera", "GBuffer", "fetch_bilinear", "fetch_nearest", "shift"} <= set(
        names
    )
    for name, obj in names.items():
        assert obj.__module__.startswith("ssfx._"), f"{name} is not re-exported"
        doc = inspect.getdoc(obj) or ""
        assert doc.strip(), f"{name} has no docstring"
        assert doc.splitlines()[0].endswith("."), (
            f"{name}: summary line ends without '.'"
        )


def test_public_functions_have_annotations_and_keyword_only_options():
    for name, obj in _public():
        if not inspect.isfunction(obj):
            continue
        sig = inspect.signature(obj)
        for p in sig.parameters.values():
            assert p.annotation is not inspect.Parameter.empty, (
                f"{name}({p.name}) unannotated"
            )
            if p.default is not inspect.Parameter.empty:
                assert p.kind is inspect.Parameter.KEYWORD_ONLY, (
                    f"{name}: optional argument {p.name} should be keyword-only"
                )
        assert sig.return_annotation is not inspect.Signature.empty, name


def test_library_never_imports_mitsuba():
    code = (
        "import sys, ssfx, ssfx.io;"
        "bad = [m for m in ('mitsuba', 'drjit', 'data_gen') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr
