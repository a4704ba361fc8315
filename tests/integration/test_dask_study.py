"""The study on Dask: a local cluster and a real scheduler + worker give the records the process pool gives."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from corobot.shared.errors import ConfigError, FaultError
from corobot.sim.study.executors import check_scheduler
from corobot.sim.study.experiment import RESULTS_FILE, StudyConfig, read_results, run_study

TINY = StudyConfig(
    experiments=("voronoi",),
    n_maps=2,
    n_trials=2,
    periods=(5.0,),
    selectors=("uniform", "regret"),
    n_steps=40,
    map_size=30,
)


def _comparable(records: list[dict]) -> list[str]:
    """Records without their timing, in a canonical order (executors finish units in any order)."""
    return sorted(json.dumps({k: v for k, v in r.items() if k != "seconds"}, sort_keys=True) for r in records)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_local_dask_cluster_gives_the_same_records_as_this_process(tmp_path):
    here = run_study(TINY, tmp_path / "here", workers=1, progress=False)
    dask = run_study(TINY, tmp_path / "dask", workers=2, scheduler="local", progress=False)
    assert sum(r["kind"] == "rollout" for r in here) == 2 * 2 * 2  # maps x trials x selectors
    assert any(r["kind"] == "lawnmower" for r in here)
    assert _comparable(dask) == _comparable(here)
    assert _comparable(read_results(tmp_path / "dask")) == _comparable(here)


def test_scheduler_addresses_are_checked():
    assert check_scheduler(None) is None and check_scheduler("local") == "local"
    assert check_scheduler("tcp://10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    with pytest.raises(ConfigError, match="--scheduler"):
        check_scheduler("10.0.0.5:8786")


def test_no_scheduler_at_the_address_is_one_fault_naming_it(tmp_path):
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(FaultError, match=f"no Dask scheduler answered at {address}"):
        run_study(TINY, tmp_path / "s", scheduler=address, progress=False)
    assert time.monotonic() - t0 < 30


@pytest.mark.system
def test_corobot_experiment_on_a_scheduler_and_worker_started_as_a_user_would(tmp_path):
    """`dask scheduler` + `dask worker` processes, `corobot experiment --scheduler`; a rerun resumes (no new units)."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    bindir = Path(sys.executable).parent
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [
        subprocess.Popen(
            [str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    ]
    try:
        procs.append(
            subprocess.Popen(
                [str(bindir / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "2", "--no-dashboard"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=env,
            )
        )
        out = tmp_path / "study"
        cmd = [
            sys.executable,
            "-m",
            "corobot",
            "experiment",
            "--scheduler",
            address,
            "--experiments",
            "voronoi",
            "--maps",
            "2",
            "--trials",
            "2",
            "--periods",
            "5",
            "--selectors",
            "uniform,regret",
            "--steps",
            "40",
            "--map-size",
            "30",
            "--no-plots",
            "--no-progress",
            "--out",
            str(out),
        ]
        first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert first.returncode == 0, first.stderr[-2000:]
        lines = (out / RESULTS_FILE).read_text().splitlines()
        rollouts = [json.loads(line) for line in lines if json.loads(line)["kind"] == "rollout"]
        assert len(rollouts) == 2 * 2 * 2
        again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr[-2000:]
        assert (out / RESULTS_FILE).read_text().splitlines() == lines  # every unit was done: nothing rerun
        here = run_study(TINY, tmp_path / "here", workers=1, progress=False)
        assert _comparable(read_results(out)) == _comparable(here)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
