"""The corobot command as a user runs it: clear one-line errors, exit status 2, never a traceback."""

import subprocess
import sys

import pytest


def corobot(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "corobot", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


@pytest.mark.parametrize("args, message", [
    (["experiment", "--periods", "1,x"], "--periods: expected a comma-separated list of float"),
    (["experiment", "--maps", "0"], "--maps: must be > 0"),
    (["experiment", "--selectors", "best", "--out", "{tmp}"], "selectors: unknown selector 'best'"),
    (["experiment", "--experiments", "file", "--out", "{tmp}"], "map_file"),
    (["experiment", "--map-file", "{tmp}/none.npy", "--experiments", "file", "--out", "{tmp}/o"], "none.npy"),
    (["experiment", "--quick", "--full"], "not allowed with argument"),
    (["plot", "{tmp}"], "holds no results.jsonl"),
    (["nonsense"], "invalid choice"),
    (["link", "--preset", "foo"], "unknown preset 'foo'"),
    (["sim", "--world", "voronoi:x"], "SEED must be a whole number"),
    (["topside", "--operator", "bogus", "--data", "{tmp}/t"], "unknown operator 'bogus'"),
    (["vehicle", "--world", "{tmp}/missing.npz"], "world file not found"),
    (["rehearse", "--selector", "nope", "--out", "{tmp}/r"], "unknown selector 'nope'"),
    (["rehearse", "--preset", "nope", "--out", "{tmp}/r"], "unknown preset 'nope'"),
])
def test_bad_input_gives_a_clear_error(tmp_path, args, message):
    result = corobot(*[a.replace("{tmp}", str(tmp_path)) for a in args], cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_help_explains_every_flag():
    result = corobot("experiment", "--help")
    assert result.returncode == 0
    for flag in ("--quick", "--full", "--out", "--maps", "--trials", "--periods", "--selectors", "--steps",
                 "--seed", "--map-file", "--workers", "--no-plots", "--no-progress", "--map-size"):
        assert flag in result.stdout


def test_tiny_study_from_the_command_line(tmp_path):
    out = tmp_path / "study"
    result = corobot("experiment", "--maps", "1", "--trials", "1", "--periods", "2,50", "--selectors", "uniform,regret",
                     "--steps", "20", "--map-size", "16", "--experiments", "voronoi", "--workers", "1",
                     "--no-progress", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert (out / "results.jsonl").read_text().count('"rollout"') == 4
    assert (out / "examples.npz").exists()
    assert (out / "figures").is_dir() and any((out / "figures").glob("*.png"))
    assert (out / "summary.md").exists()
