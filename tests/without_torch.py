"""Running Python as the core install (no ``[train]`` extra) has it: ``import torch`` fails.

The suite's own environment has torch (the ``dev`` extra pulls in ``train``), so a fresh
interpreter is started with a finder first on ``sys.meta_path`` that refuses ``torch`` and
every ``torch.*`` module, exactly as Python refuses a package that is not installed.
"""

from __future__ import annotations

import subprocess
import sys

BLOCK_TORCH = """
import importlib.abc, sys

class _NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "torch":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, _NoTorch())
"""


def run_without_torch(code: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run the Python source ``code`` in a new interpreter without torch; stdout and stderr
    are captured as text. Raises AssertionError, with both streams, when it exits non-zero."""
    done = subprocess.run(
        [sys.executable, "-c", BLOCK_TORCH + code],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    streams = f"--- stdout\n{done.stdout}\n--- stderr\n{done.stderr}"
    assert done.returncode == 0, f"exit {done.returncode} without torch\n{streams}"
    return done
