"""`corobot rehearse` by default: the vehicle sees for itself, given the survey area and never the world file."""

import json
import shlex
import subprocess

import numpy as np

from tests.harness.rehearsal import rehearse_argv


def rehearse(out, *extra, timeout=180):
    return subprocess.run(
        rehearse_argv(out, no_progress=True, extra=extra),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def vehicle_argv(out):
    (line,) = [line for line in (out / "commands.txt").read_text().splitlines() if line.startswith("corobot vehicle ")]
    return shlex.split(line)


def test_default_rehearsal_vehicle_learns_without_the_world_file(tmp_path):
    out = tmp_path / "mission"
    result = rehearse(out, "--steps", "70", "--preset", "lan", "--time-scale", "40")
    assert result.returncode == 0, result.stdout + result.stderr
    argv = vehicle_argv(out)
    assert "--world" not in argv and not any("world.npz" in a for a in argv)
    assert argv[argv.index("--observation") + 1] == "learned"
    assert argv[argv.index("--area") + 1] == "100x100" and float(argv[argv.index("--cell-size-m") + 1]) == 2.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 70
    assert summary["labels_applied_onboard"] > 0
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    log = (out / "vehicle" / "vehicle.log").read_text()
    assert "observation learned, survey area 100x100 cells of 2 m" in log
    assert "'bad_images': 0" in log  # the simulator's camera images are all usable


def test_commands_for_learned_prior_and_oracle(tmp_path):
    """The vehicle's command line per mode (no processes started): only the oracle is given the world."""
    import argparse

    from corobot.sim.rehearsal.rehearse import add_arguments, commands, write_prior_map
    from corobot.sim.world.world_file import resolve_world, save_world
    from corobot.vehicle.prior import load_prior_map

    p = argparse.ArgumentParser()
    add_arguments(p)
    wf = resolve_world("voronoi:2,size=40x30", cell_size_m=1.5)
    world = save_world(tmp_path / "world.npz", wf.world, cell_size_m=1.5, name=wf.name)
    by_mode = {}
    for mode in ("oracle", "learned", "learned+prior"):
        args = p.parse_args(["--observation", mode, "--prior-factor", "8"])
        write_prior_map(args, tmp_path, world)
        by_mode[mode] = commands(args, tmp_path, world)["vehicle"]
    assert by_mode["oracle"][by_mode["oracle"].index("--world") + 1] == str(world)
    assert "--area" not in by_mode["oracle"]
    for mode in ("learned", "learned+prior"):
        argv = by_mode[mode]
        assert "--world" not in argv and argv[argv.index("--observation") + 1] == mode
        assert argv[argv.index("--area") + 1] == "40x30" and argv[argv.index("--cell-size-m") + 1] == "1.5"
    assert "--prior-map" not in by_mode["learned"]
    prior = by_mode["learned+prior"][by_mode["learned+prior"].index("--prior-map") + 1]
    assert prior == str(tmp_path / "prior-map.npz")
    with np.load(prior) as data:
        assert data["prior_classes"].shape[:2] == (5, 4)  # ceil(40 / 8) x ceil(30 / 8) survey cells
    assert load_prior_map(prior, shape=(40, 30), cell_size_m=1.5).shape[:2] == (40, 30)  # fits the vehicle's area
