"""pytest plugin of ssfx, loaded through the `pytest11` entry point `ssfx`.

This module declares the plugin's options, fixtures and hooks and imports
nothing from `ssfx` when pytest loads it: `ssfx.testing.plugin` holds the
implementation and is imported when a hook or fixture runs, after jaxtyping's
import hook (`--jaxtyping-packages=ssfx,...`) is installed; importing `ssfx` any
earlier makes jaxtyping refuse to start. See `ssfx.testing` for the design.
"""

from __future__ import annotations

import sys

import pytest

_PUSHED = pytest.StashKey[bool]()
_items: list = []  # the test being run (a stack: pytester runs pytest inside a test)


def current_item():
    """The pytest item being run, or `None` (read by `ssfx.testing`)."""
    return _items[-1] if _items else None


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("ssfx", "ssfx reference-image tests")
    group.addoption(
        "--ssfx-diagnostics",
        metavar="DIR",
        default=None,
        help="write the diagnostics of failed image comparisons (actual, reference "
        "and error EXRs, side-by-side PNG) to DIR/<test id>/ (default: a folder "
        "under pytest's basetemp)",
    )
    group.addoption(
        "--ssfx-regenerate",
        action="store_true",
        default=False,
        help="regenerate the references the selected tests read through the "
        "ssfx_reference fixture, with their registered regenerators (rendering "
        "with data_gen), and skip those comparisons; without it references are "
        "never written",
    )
    parser.addini(
        "ssfx_reference_dir",
        "folder (relative to rootdir) where ssfx_reference looks up reference names",
        default="tests/references",
    )


_REFERENCES = "ssfx.testing._references"


@pytest.hookimpl(wrapper=True)
def pytest_sessionstart(session):
    # Regenerators are registered when test modules are imported, into a registry
    # of the process. A session started inside a test (pytester) gets its own,
    # so that the outer session's registrations neither leak in nor get lost.
    # At the top level ssfx.testing is not imported yet and there is nothing to do.
    references = sys.modules.get(_REFERENCES)
    if references is not None:
        references.push_registry()
        session.config.stash[_PUSHED] = True
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_sessionfinish(session, exitstatus):
    try:
        return (yield)
    finally:
        if session.config.stash.get(_PUSHED, False):
            sys.modules[_REFERENCES].pop_registry()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _items.append(item)
    try:
        return (yield)
    finally:
        _items.pop()


def pytest_report_header(config):
    # Without importing ssfx: this runs in every pytest session of the environment.
    mode = "regenerate references" if config.getoption("ssfx_regenerate") else "compare"
    where = config.getoption("ssfx_diagnostics") or "<basetemp>/ssfx-diagnostics"
    return [
        f"ssfx: {mode}; reference names in {config.getini('ssfx_reference_dir')}; "
        f"diagnostics in {where}"
    ]


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    plugin = sys.modules.get("ssfx.testing.plugin")
    if plugin is not None:  # nothing to report when no test used ssfx.testing
        plugin.terminal_summary(terminalreporter, config)


@pytest.fixture
def ssfx_diagnostics(request):
    """The folder (a `pathlib.Path`, created) where this test's diagnostics go."""
    from ssfx.testing.plugin import diagnostics_dir_for

    return diagnostics_dir_for(request.node)


@pytest.fixture
def ssfx_reference(request):
    """Reference files for this test: `.image`, `.gbuffer`, `.frame`, `.check`,
    `.regenerator` (see `ssfx.testing.References`)."""
    from ssfx.testing.plugin import make_references

    return make_references(request)
