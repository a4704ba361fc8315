"""Where a result came from: corobot's version and revision, and the numeric libraries under it.

A study's floats depend in their last bits on the CPU and the library builds (summation order, SIMD
width), and its choices can depend on those bits where the planner breaks a tie. So a study records
what made it (``study.json``'s ``provenance``), and a resume on something else says so, instead of
leaving a reader to guess why two folders differ. Reads only package metadata and, in a git checkout,
``git rev-parse``: no heavy import, so ``corobot --version`` stays instant.
"""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

#: the distributions whose versions can change a study's numbers
NUMERIC_LIBRARIES = ("numpy", "scipy", "scikit-learn", "numba", "scikit-image")


def corobot_version() -> str:
    try:
        return metadata.version("corobot")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def git_revision() -> str | None:
    """The checkout's commit, with ``+dirty`` if it has uncommitted changes; None outside a checkout."""
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("+dirty" if dirty else "")


def provenance() -> dict:
    """corobot's version and revision, Python, the machine, and each numeric library's version."""
    libraries: dict[str, str | None] = {}
    for name in NUMERIC_LIBRARIES:
        try:
            libraries[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            libraries[name] = None
    return {
        "corobot": corobot_version(),
        "revision": git_revision(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "libraries": libraries,
    }


def version_line() -> str:
    """``corobot --version``'s line."""
    p = provenance()
    rev = f" ({p['revision']})" if p["revision"] else ""
    libs = ", ".join(f"{k} {v}" for k, v in p["libraries"].items() if v)
    return f"corobot {p['corobot']}{rev}; Python {p['python']} on {p['machine']}; {libs}"
