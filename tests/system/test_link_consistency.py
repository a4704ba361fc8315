"""One link model everywhere: the in-process link mode and a rehearsal over real processes agree.

The same world, preset, seeds, step period and thumbnail budget, once through
`corobot rehearse` (four processes, Zenoh, MAVLink, wall-clock time) and once
through `run_mission(labelling="link")` (one process, simulated time). Label
timing differs only by scheduling jitter and the rehearsal's start-up; we
assert the label counts and the spacing of label arrivals agree closely.
"""

import json
import subprocess

import numpy as np
import pytest

from corobot.sim.study.rollout import MissionConfig, run_mission
from corobot.vehicle.executive import ExecutiveConfig
from corobot.vehicle.store import read_jsonl
from tests.harness.rehearsal import rehearse_argv

STEPS, PRESET, STEP_S = 80, "whoi-psk5", 2.0


def test_in_process_link_mode_matches_a_rehearsal(tmp_path):
    out = tmp_path / "mission"
    result = subprocess.run(
        rehearse_argv(
            out,
            no_progress=True,
            steps=STEPS,
            preset=PRESET,
            step_period_s=STEP_S,
            time_scale=10,
            # the in-process run's observation (MissionConfig's default), which also keeps the vehicle's step
            # short: a learned step with the best-thumbnail search can outlast its wall-time slot beside a busy
            # CPU, which stretches the mission's time and lets more labels in than the model (14 against 12)
            observation="oracle",
            seed=0,
        ),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    observations = read_jsonl(out / "vehicle" / "observations.jsonl")
    t0 = observations[0]["stamp_s"]
    rehearsal_steps = [(r["applied_s"] - t0) / STEP_S for r in read_jsonl(out / "vehicle" / "labels.jsonl")]

    world = np.load(out / "world.npz")
    config = MissionConfig(
        n_steps=STEPS,
        labelling="link",
        link_preset=PRESET,
        step_s=STEP_S,
        thumbnail_bytes=300,
        executive=ExecutiveConfig(selector="regret"),
    )
    sim = run_mission(
        world["topic_z"], world["interest"], config, trial_seed=0, start_heading_rad=0.0, executive_seed=0
    )
    in_process_steps = [q[0] for q in sim.queries][1:]  # each later request goes out as a label arrives

    report = {"rehearsal_label_steps": rehearsal_steps, "in_process_label_steps": in_process_steps}
    (tmp_path / "comparison.json").write_text(json.dumps(report))
    assert len(rehearsal_steps) >= 4, report
    assert abs(len(rehearsal_steps) - sim.n_labels) <= 1, report
    spacing_rehearsal = np.diff(rehearsal_steps).mean()
    spacing_in_process = np.diff(in_process_steps).mean()
    assert spacing_rehearsal == pytest.approx(spacing_in_process, rel=0.2), report
