"""One import namespace (issue 20): the design card's folders install under ``corobot.``, and nothing else
lands at the top of site-packages, where ``import shared`` or ``import sim`` would collide with anything else
so named."""

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PARTS = ("vehicle", "topside", "link", "shared", "sim")


def _tree_packages() -> set[str]:
    found = {"corobot"}
    for part in PARTS:
        for init in (ROOT / part).rglob("__init__.py"):
            found.add("corobot." + ".".join(init.parent.relative_to(ROOT).parts))
    return found


def test_every_package_in_the_tree_is_listed_in_pyproject():
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert set(listed) == _tree_packages()


def test_installed_parts_import_under_corobot_only(tmp_path):
    probe = (
        "import importlib.util as u, corobot.vehicle.executive, corobot.shared.messages, corobot.sim.study;"
        "print(sorted(n for n in %r if u.find_spec(n)))" % (PARTS,)
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="needs the source checkout")
def test_the_wheel_puts_only_corobot_at_the_top(tmp_path):
    # built from a copy of the tracked files, so the checkout gets no build/ or egg-info of the test's making
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True, timeout=60)
    src = tmp_path / "src"
    for name in listed.stdout.decode().split("\0"):
        if name and (ROOT / name).is_file() and not name.startswith(("docs/", "benchmarks/")):
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path),
            str(src),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("corobot-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    tops = {name.split("/")[0] for name in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"corobot"}
    assert any(n.startswith("corobot/topside/static/") for n in names)  # the console page ships
