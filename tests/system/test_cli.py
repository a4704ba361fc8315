"""The corobot command as a user runs it: clear one-line errors, exit status 2, never a traceback.

Bad command lines are checked in this process (:func:`run_in_process`: ``corobot.cli.main(argv)``, the status
and stderr a user would get, about 3x faster than a subprocess each); a few cases also run as a subprocess
(``python -m corobot``), so the entry point itself is exercised.
"""

import logging
import subprocess
import sys
from types import SimpleNamespace

import pytest

from corobot import cli


def corobot(*args, cwd=None, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "corobot", *args], capture_output=True, text=True, timeout=timeout, cwd=cwd
    )


def run_in_process(args, capsys, monkeypatch, cwd):
    """``corobot ARGS`` as ``cli.main`` runs it here: (returncode, stdout, stderr) like subprocess.run's.
    Logging handlers a command installs are removed afterwards, so one case cannot leak into the next."""
    monkeypatch.chdir(cwd)
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    capsys.readouterr()
    try:
        try:
            status = cli.main(list(args))
        except SystemExit as exc:  # argparse's own errors and --help
            status = exc.code if isinstance(exc.code, int) else 2
    finally:
        for handler in [h for h in root.handlers if h not in handlers]:
            root.removeHandler(handler)
            handler.close()
        root.setLevel(level)
    out = capsys.readouterr()
    return SimpleNamespace(returncode=status, stdout=out.out, stderr=out.err)


@pytest.mark.parametrize(
    "args, message",
    [
        (["experiment", "--periods", "1,x"], "--periods: expected a comma-separated list of float"),
        (["experiment", "--maps", "0"], "--maps: must be > 0"),
        (["experiment", "--selectors", "best", "--out", "{tmp}"], "selectors: unknown selector 'best'"),
        (["experiment", "--experiments", "file", "--out", "{tmp}"], "map_file"),
        (["experiment", "--map-file", "{tmp}/none.npy", "--experiments", "file", "--out", "{tmp}/o"], "none.npy"),
        (["experiment", "--quick", "--full"], "not allowed with argument"),
        (["plot", "{tmp}"], "holds no results.jsonl"),
        (["plot", "{tmp}/garbage-study"], "garbage-study/results.jsonl holds no study records"),
        (["plot", "{tmp}/garbage-study", "--claims"], "garbage-study/results.jsonl holds no study records"),
        (["plot", "{tmp}/torn-protocol"], "study.json: unreadable study protocol"),
        (["nonsense"], "invalid choice"),
        (["link", "--preset", "foo"], "unknown preset 'foo'"),
        (["sim", "--world", "voronoi:x"], "SEED must be a whole number"),
        (["topside", "--operator", "bogus", "--data", "{tmp}/t"], "unknown operator 'bogus'"),
        (["vehicle", "--observation", "oracle", "--world", "{tmp}/missing.npz"], "world file not found"),
        (
            ["vehicle", "--observation", "oracle", "--world", "{tmp}/empty.npz"],
            "empty.npz: not a readable .npz world file",
        ),
        (
            ["vehicle", "--observation", "oracle", "--world", "{tmp}/truncated.npz"],
            "not a readable .npz world file (BadZipFile",
        ),
        (["vehicle", "--data", "{tmp}/v"], "needs the survey area: --area NXxNY and --cell-size-m M"),
        (["vehicle", "--area", "100x100", "--data", "{tmp}/v"], "needs the survey area: --cell-size-m M"),
        (["vehicle", "--area", "100by100"], "argument --area: expected NXxNY"),
        (
            ["vehicle", "--observation", "learned+prior", "--area", "9x9", "--cell-size-m", "2"],
            "needs --prior-map FILE",
        ),
        (["vehicle", "--world", "{tmp}/w.npz", "--area", "9x9", "--cell-size-m", "2"], "only the oracle reads a world"),
        (["vehicle", "--observation", "oracle"], "the oracle observation model needs a world file"),
        (["rehearse", "--selector", "nope", "--out", "{tmp}/r"], "unknown selector 'nope'"),
        (["rehearse", "--preset", "nope", "--out", "{tmp}/r"], "unknown preset 'nope'"),
        (
            ["rehearse", "--operator", "bogus", "--out", "{tmp}/r"],
            "unknown operator 'bogus' (known: oracle, noisy, slow, intermittent, manual, web",
        ),
        (["rehearse", "--operator", "noisy+web", "--out", "{tmp}/r"], "web cannot be combined"),
        (["rehearse", "--blackout=-10:-5", "--out", "{tmp}/r"], "START must be >= 0"),
        (["rehearse", "--blackout=0:inf", "--out", "{tmp}/r"], "START and END must be finite"),
        (
            ["link", "--blackout=-10:-5", "--vehicle-listen", "tcp/127.0.0.1:1", "--topside-listen", "tcp/127.0.0.1:2"],
            "argument --blackout: START must be >= 0",
        ),
        (
            ["link", "--blackout=0:inf", "--vehicle-listen", "tcp/127.0.0.1:1", "--topside-listen", "tcp/127.0.0.1:2"],
            "argument --blackout: START and END must be finite",
        ),
        (
            ["link", "--blackout=5:5", "--vehicle-listen", "tcp/127.0.0.1:1", "--topside-listen", "tcp/127.0.0.1:2"],
            "argument --blackout: END must be after START",
        ),
        (
            [
                "link",
                "--vehicle-listen",
                "tcp/127.0.0.1:1",
                "--topside-listen",
                "tcp/127.0.0.1:2",
                "--connect-timeout-s",
                "0",
            ],
            "--connect-timeout-s: must be a finite number > 0",
        ),
        (
            ["vehicle", "--area", "9x9", "--cell-size-m", "2", "--insecure", "--data", "{tmp}/v"],
            "corobot vehicle: error: --listen: give --listen ENDPOINT",
        ),
        (
            [
                "vehicle",
                "--area",
                "9x9",
                "--cell-size-m",
                "2",
                "--insecure",
                "--data",
                "{tmp}/a-file",
                "--listen",
                "tcp/127.0.0.1:1",
            ],
            "corobot vehicle: error: --data: {tmp}/a-file is a file, not a folder",
        ),
        (
            ["topside", "--operator", "web", "--insecure", "--data", "{tmp}/a-file", "--listen", "tcp/127.0.0.1:1"],
            "corobot topside: error: --data: {tmp}/a-file is a file, not a folder",
        ),
        (["topside", "--operator", "web", "--insecure", "--data", "{tmp}/t"], "give --listen ENDPOINT"),
        (
            ["experiment", "--out", "{tmp}/a-file/study", "--maps", "1"],
            "corobot experiment: error: --out: cannot create folder {tmp}/a-file/study: part of that path is a file",
        ),
        (
            [
                "link",
                "--vehicle-listen",
                "tcp/127.0.0.1:1",
                "--topside-listen",
                "tcp/127.0.0.1:2",
                "--log-dir",
                "{tmp}/a-file",
            ],
            "corobot link: error: --log-dir: {tmp}/a-file is a file, not a folder",
        ),
        (
            [
                "link",
                "--mission",
                "dive8",
                "--data",
                "{tmp}/dive7-link",
                "--vehicle-listen",
                "tcp/127.0.0.1:1",
                "--topside-listen",
                "tcp/127.0.0.1:2",
            ],
            "--data: {tmp}/dive7-link holds mission 'dive7', not 'dive8'",
        ),
    ],
)
def test_bad_input_gives_a_clear_error(tmp_path, args, message, capsys, monkeypatch):
    (tmp_path / "dive7-link").mkdir()
    (tmp_path / "dive7-link" / "mission-id.json").write_text('{"mission_id": "dive7"}\n')
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "truncated.npz").write_bytes(b"PK\x03\x04\x14\x00\x00\x00\x08\x00")
    (tmp_path / "a-file").write_text("not a folder")
    (tmp_path / "garbage-study").mkdir()
    (tmp_path / "garbage-study" / "results.jsonl").write_text('{"kind": "rollout", "experiment": 3}\n[1, 2]\n')
    (tmp_path / "torn-protocol").mkdir()
    (tmp_path / "torn-protocol" / "results.jsonl").write_text(
        '{"kind": "lawnmower", "experiment": "voronoi", "map": 0, "path": 0, "reward_rate": 0.5}\n'
    )
    (tmp_path / "torn-protocol" / "study.json").write_text('{"experiments": ["vor')
    result = run_in_process([a.replace("{tmp}", str(tmp_path)) for a in args], capsys, monkeypatch, tmp_path)
    assert result.returncode == 2
    assert message.replace("{tmp}", str(tmp_path)) in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "r").exists()  # rehearse starts nothing (and writes nothing) on bad input


@pytest.mark.parametrize(
    "args, message",
    [
        (["experiment", "--maps", "0"], "--maps: must be > 0"),
        (["vehicle", "--observation", "oracle", "--world", "{tmp}/missing.npz"], "world file not found"),
        (["nonsense"], "invalid choice"),
    ],
)
def test_bad_input_as_a_subprocess_too(tmp_path, args, message):
    result = corobot(*[a.replace("{tmp}", str(tmp_path)) for a in args], cwd=tmp_path)
    assert result.returncode == 2 and message.replace("{tmp}", str(tmp_path)) in result.stderr
    assert "Traceback" not in result.stderr


def test_help_explains_every_flag():
    result = corobot("experiment", "--help")
    assert result.returncode == 0
    for flag in (
        "--quick",
        "--full",
        "--out",
        "--maps",
        "--trials",
        "--periods",
        "--selectors",
        "--steps",
        "--seed",
        "--map-file",
        "--workers",
        "--no-plots",
        "--no-progress",
        "--map-size",
        "--scheduler",
        "--interest",
        "--regions",
        "--smoothing-cells",
        "--topics",
    ):
        assert flag in result.stdout


def test_tiny_study_from_the_command_line(tmp_path):
    out = tmp_path / "study"
    result = corobot(
        "experiment",
        "--maps",
        "1",
        "--trials",
        "1",
        "--periods",
        "2,50",
        "--selectors",
        "uniform,regret",
        "--steps",
        "20",
        "--map-size",
        "16",
        "--experiments",
        "voronoi",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    assert (out / "results.jsonl").read_text().count('"rollout"') == 4
    assert (out / "examples.npz").exists()
    assert (out / "figures").is_dir() and any((out / "figures").glob("*.png"))
    assert (out / "summary.md").exists()


def one_error_line(result):
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def test_a_bad_prior_map_is_one_line_before_anything_is_written(tmp_path, capsys, monkeypatch):
    import numpy as np

    from corobot.sim.world.prior_map import save_prior_map

    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 not really a zip file")
    np.savez(tmp_path / "not-a-prior.npz", topic_z=np.zeros((2, 2, 2)))
    save_prior_map(
        tmp_path / "wrong-extent.npz", np.full((10, 10, 3), 1 / 3), extent_north_m=100.0, extent_east_m=100.0
    )
    learned = [
        "vehicle",
        "--observation",
        "learned+prior",
        "--area",
        "100x100",
        "--cell-size-m",
        "2",
        "--data",
        str(tmp_path / "v"),
    ]

    def corobot_here(*args):
        return run_in_process(args, capsys, monkeypatch, tmp_path)

    line = one_error_line(corobot_here(*learned, "--prior-map", str(tmp_path / "corrupt.npz")))
    assert "corrupt.npz: not a readable .npz prior map file (BadZipFile" in line
    line = one_error_line(corobot_here(*learned, "--prior-map", str(tmp_path / "not-a-prior.npz")))
    assert "not a prior map file: missing key 'prior_classes' (and 'extent_m'); found keys ['topic_z']" in line
    line = one_error_line(corobot_here(*learned, "--prior-map", str(tmp_path / "wrong-extent.npz")))
    assert "prior map covers 100 x 100 m from origin (0, 0), but the survey area is 200 x 200 m" in line
    line = one_error_line(corobot_here(*learned, "--prior-map", str(tmp_path / "none.npz")))
    assert "none.npz: prior map file not found" in line
    line = one_error_line(corobot_here("vehicle", "--data", str(tmp_path / "v")))  # learned, no area
    assert line.startswith("corobot vehicle: error: area: --observation learned needs the survey area")
    assert not (tmp_path / "v").exists() and not (tmp_path / "vehicle-data").exists()


def test_vehicle_help_explains_the_observation_flags():
    result = corobot("vehicle", "--help")
    assert result.returncode == 0
    for flag in (
        "--observation",
        "oracle",
        "learned+prior",
        "--area",
        "--cell-size-m",
        "--origin",
        "--prior-map",
        "--topics",
        "--world",
    ):
        assert flag in result.stdout


# -- faults at run time: one line, status 1, promptly ----------------------------------------------------------

import socket  # noqa: E402
import time  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_fault_line(result, command: str) -> str:
    """The one ``corobot <command>: error:`` line of a run that exited 1 (log lines may come before it)."""
    errors = [line for line in result.stderr.splitlines() if line.startswith(f"corobot {command}: error:")]
    assert result.returncode == 1 and len(errors) == 1, result.stderr
    assert "Traceback" not in result.stderr and ".rs:" not in errors[0], result.stderr
    return errors[0]


VEHICLE = ["vehicle", "--area", "9x9", "--cell-size-m", "2", "--insecure"]


def test_a_port_in_use_is_one_line_naming_it(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        line = one_fault_line(
            corobot(*VEHICLE, "--data", str(tmp_path / "v"), "--listen", endpoint, cwd=tmp_path), "vehicle"
        )
        assert f"cannot listen on {endpoint} on the vehicle network (--listen): the port is already in use" in line
        line = one_fault_line(
            corobot(
                "link", "--vehicle-listen", endpoint, "--topside-listen", f"tcp/127.0.0.1:{free_port()}", cwd=tmp_path
            ),
            "link",
        )
        assert f"cannot listen on {endpoint} on the vehicle network (--vehicle-listen): the port is already" in line
        line = one_fault_line(
            corobot(
                "topside",
                "--operator",
                "web",
                "--web-port",
                "0",
                "--insecure",
                "--data",
                str(tmp_path / "t"),
                "--listen",
                endpoint,
                cwd=tmp_path,
            ),
            "topside",
        )
        assert f"cannot listen on {endpoint} on the topside network (--listen)" in line


@pytest.mark.parametrize(
    "argv",
    [
        [*VEHICLE, "--data", "{tmp}/v", "--connect", "{hub}"],
        ["link", "--vehicle-connect", "{hub}", "--topside-listen", "tcp/127.0.0.1:{port}"],
        ["topside", "--operator", "web", "--web-port", "0", "--insecure", "--data", "{tmp}/t", "--connect", "{hub}"],
    ],
    ids=["vehicle", "link", "topside"],
)
def test_an_unreachable_hub_fails_within_the_connect_timeout_in_one_line(tmp_path, argv):
    hub = f"tcp/127.0.0.1:{free_port()}"  # closed: nobody listens there
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{hub}", hub).replace("{port}", str(free_port())) for a in argv]
    t0 = time.monotonic()
    result = corobot(*argv, "--connect-timeout-s", "1", cwd=tmp_path)
    took = time.monotonic() - t0
    line = one_fault_line(result, argv[0])
    assert f"no Zenoh hub answered at {hub}" in line and "within 1 s (--connect-timeout-s)" in line
    assert took < 30, f"took {took:.1f} s"  # start-up (imports) + 1 s, never the old 30 s default wait


def test_rehearse_says_when_nobody_labelled():
    from corobot.sim.rehearsal.rehearse import nobody_labelled

    assert nobody_labelled({"labels_sent_topside": 3, "requests_sent_by_vehicle": 4}, "web") is None
    line = nobody_labelled({"labels_sent_topside": 0, "requests_sent_by_vehicle": 2}, "web")
    assert line == (
        "nobody labelled: the topside sent no label for 2 label request(s); nobody logged in to the "
        "labelling page (its link is printed above and in topside.out)"
    )
    assert "the noisy+slow bot answered nothing" in nobody_labelled({"labels_sent_topside": 0}, "noisy+slow")


def test_a_rehearsal_refused_for_a_bad_world_leaves_no_mission_folder(tmp_path):
    result = corobot("rehearse", "--world", "voronoi:x", "--no-progress", cwd=tmp_path)  # default --out
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "corobot rehearse: error:" in result.stderr and "SEED must be a whole number" in result.stderr
    assert not list(tmp_path.glob("runs/rehearsal-*")), list(tmp_path.glob("runs/*"))
    given = tmp_path / "mine"
    assert (
        corobot("rehearse", "--world", str(tmp_path / "missing.npz"), "--out", str(given), cwd=tmp_path).returncode == 2
    )
    assert not given.exists()


def test_corobot_command_takes_the_connect_timeout_its_error_names(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"  # closed: nobody listens there
    result = corobot("command", "--insecure", "--connect", hub, "--connect-timeout-s", "1", "start", cwd=tmp_path)
    line = one_fault_line(result, "command")
    assert f"no Zenoh hub answered at {hub}" in line and "within 1 s (--connect-timeout-s)" in line
    assert "--connect-timeout-s" in corobot("command", "--help").stdout


def test_plot_of_a_missing_full_study_suggests_the_full_protocol(tmp_path):
    result = corobot("plot", str(tmp_path / "results" / "full"), cwd=tmp_path)
    assert result.returncode == 2
    assert f"run 'corobot experiment --full --out {tmp_path / 'results' / 'full'}'" in result.stderr
    quick = corobot("plot", str(tmp_path / "results" / "quick"), cwd=tmp_path)
    assert "corobot experiment --quick --out" in quick.stderr
