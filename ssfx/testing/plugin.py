"""The pytest plugin's implementation: per-session state, fixtures' objects.

pytest loads the plugin through the `pytest11` entry point `ssfx =
"ssfx_pytestplugin"`, a top-level module that declares the options, fixtures
and hooks and imports this module only when they run. It cannot be this
module: importing `ssfx.testing.plugin` imports the `ssfx` package, and an
entry-point plugin is imported before `--jaxtyping-packages=ssfx,...` installs
its import hook, which then refuses to start ("jaxtyping cannot check these
packages because they are already imported: ssfx"). `hypothesis` ships its
plugin as `_hypothesis_pytestplugin` for the same kind of reason.

Options (`pytest --help`, group "ssfx"):

- `--ssfx-diagnostics DIR`: diagnostics of failed comparisons go to
  `DIR/<test id>/` (default: `<pytest basetemp>/ssfx-diagnostics/<test id>/`).
- `--ssfx-regenerate`: regenerate every reference the selected tests reach
  through `ssfx_reference`, with its registered regenerator, and skip their
  comparisons.
- ini `ssfx_reference_dir` (default `tests/references`): where reference
  *names* are looked up.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from ._context import FALLBACK_DIR
from ._references import References, RegenerationRecord


@dataclass
class SessionState:
    """What the plugin knows for one pytest run (stored in `config.stash`)."""

    rootdir: Path
    invocation_dir: Path
    diagnostics_option: Path | None
    regenerate: bool
    reference_dir: Path
    regenerated: dict[Path, RegenerationRecord] = field(default_factory=dict)
    diagnostics_written: dict[str, Path] = field(default_factory=dict)


_STATE = pytest.StashKey[SessionState]()


def state(config: pytest.Config) -> SessionState:
    """The session's state, created on first use."""
    found = config.stash.get(_STATE, None)
    if found is None:
        rootdir = Path(config.rootpath)
        option = config.getoption("ssfx_diagnostics", None)
        invocation = Path(config.invocation_params.dir)
        ref_dir = Path(config.getini("ssfx_reference_dir") or "tests/references")
        found = SessionState(
            rootdir=rootdir,
            invocation_dir=invocation,
            diagnostics_option=None if option is None else (invocation / option),
            regenerate=bool(config.getoption("ssfx_regenerate", False)),
            reference_dir=ref_dir if ref_dir.is_absolute() else rootdir / ref_dir,
        )
        config.stash[_STATE] = found
    return found


def diagnostics_base(config: pytest.Config) -> Path:
    """The folder holding every test's diagnostics folder."""
    st = state(config)
    if st.diagnostics_option is not None:
        return st.diagnostics_option
    factory = getattr(config, "_tmp_path_factory", None)  # pytest's tmp_path plugin
    if factory is not None:
        return factory.getbasetemp() / "ssfx-diagnostics"
    return st.invocation_dir / FALLBACK_DIR


def folder_name_for(nodeid: str) -> str:
    """A file-name-safe, unique folder name for a test id."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", nodeid.replace("::", "__")).strip("._")
    if len(name) > 100:
        digest = hashlib.sha1(nodeid.encode()).hexdigest()[:10]
        name = f"{name[:89]}_{digest}"
    return name or "test"


def diagnostics_dir_for(item: pytest.Item) -> Path:
    """The diagnostics folder of a test (created)."""
    folder = diagnostics_base(item.config) / folder_name_for(item.nodeid)
    folder.mkdir(parents=True, exist_ok=True)
    state(item.config).diagnostics_written[item.nodeid] = folder
    return folder


def make_references(request: pytest.FixtureRequest) -> References:
    """The `ssfx_reference` fixture's value for one test."""
    st = state(request.config)
    return References(
        rootdir=st.rootdir,
        reference_dir=st.reference_dir,
        regenerate=st.regenerate,
        log=st.regenerated,
        nodeid=request.node.nodeid,
    )


def terminal_summary(terminalreporter, config: pytest.Config) -> None:
    st = config.stash.get(_STATE, None)
    if st is None:
        return
    if st.regenerated:
        terminalreporter.section("ssfx: regenerated references")
        for rec in st.regenerated.values():
            try:
                shown = rec.path.relative_to(st.rootdir.resolve())
            except ValueError:
                shown = rec.path
            terminalreporter.write_line(
                f"{shown}  ({rec.origin}, {rec.seconds:.2f} s, for {rec.nodeid})"
            )
    failed = {
        r.nodeid
        for r in terminalreporter.stats.get("failed", [])
        if getattr(r, "when", "call") == "call"
    }
    folders = [
        f
        for nodeid, f in st.diagnostics_written.items()
        if nodeid in failed and any(f.iterdir())
    ]
    if folders:
        terminalreporter.section("ssfx: diagnostics of failed comparisons")
        for folder in folders:
            terminalreporter.write_line(str(folder))
