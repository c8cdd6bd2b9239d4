"""Where diagnostics go when the caller does not say: the running test's folder.

The pytest plugin (`ssfx_pytestplugin`, loaded through the `pytest11` entry
point) records the test being run. This module asks it through `sys.modules`
instead of importing it: outside a pytest run the plugin is not loaded, and
there is no current test to ask about.
"""

from __future__ import annotations

import sys
from pathlib import Path

PLUGIN_MODULE = "ssfx_pytestplugin"

#: Folder (relative to the working directory) used outside a pytest run.
FALLBACK_DIR = ".ssfx-diagnostics"


def current_test_diagnostics_dir() -> Path | None:
    """The running test's diagnostics folder (created), or `None` outside pytest."""
    plugin = sys.modules.get(PLUGIN_MODULE)
    if plugin is None:
        return None
    item = plugin.current_item()
    if item is None:
        return None
    from .plugin import diagnostics_dir_for

    return diagnostics_dir_for(item)


def default_diagnostics_dir() -> Path:
    """The running test's folder, else `./.ssfx-diagnostics` (absolute)."""
    folder = current_test_diagnostics_dir()
    if folder is not None:
        return folder
    return (Path.cwd() / FALLBACK_DIR).resolve()
