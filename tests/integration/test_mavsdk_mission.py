"""MAVSDK's Mission plugin flies a mission on `corobot sim --frame copter|rover`, end to end, as a MAVSDK user would.

MAVSDK 4.1 translates flight modes only for ArduPilot copters, planes and
rovers, so ``Mission.start_mission()`` (a MAV_CMD_DO_SET_MODE to the vehicle's
AUTO number) needs ``--frame copter`` or ``--frame rover``; with the default
``sub`` it never sends a packet, and ``Action.return_to_launch()`` fails the same way. The client runs in its own
process with the
``mavsdk`` wheel's bundled mavsdk_server library: discovery, upload (Mission
plugin items, with a speed, so a DO_CHANGE_SPEED item travels too), download,
arm, start_mission, progress to the last item, Action.hold() (the frame's
hold mode), disarm. The MAVSDK-side script is shared with
benchmarks/bench_ground_stations.py, which times it.
"""

import json
import subprocess
import sys
import textwrap

import pytest

from tests.integration.test_third_party_client import free_udp_port, start_sim, stop_sim

LAT0, LON0 = 42.3601, -71.0942  # the simulator's default origin (sim.autopilot.kinematics.GeoOrigin)

#: The MAVSDK side: ``python -c CLIENT PORT``; one JSON line per event on stdout.
CLIENT = textwrap.dedent("""
    import json, math, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan, MissionError
    from mavsdk.plugins.telemetry import Telemetry

    def out(**kw):
        print(json.dumps(kw), flush=True)

    def wait(cond, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not cond():
            time.sleep(0.02)
        return cond()

    port = int(sys.argv[1])
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = m.first_autopilot(15.0)
    if system is None:
        out(event="no_autopilot"); sys.exit(1)
    out(event="discovered", vehicle=system.vehicle_type().name)
    action, mission, tel = Action(system), Mission(system), Telemetry(system)
    lat0, lon0 = 42.3601, -71.0942
    def item(dn, de, speed=None):
        lat = lat0 + math.degrees(dn / 6371008.8)
        lon = lon0 + math.degrees(de / (6371008.8 * math.cos(math.radians(lat0))))
        return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=0.0, speed_m_s=speed,
                           is_fly_through=True, acceptance_radius_m=1.0)
    # ArduPilot keeps item 0 for home and never flies it: the first item is home.
    mission.upload_mission(MissionPlan([item(0, 0), item(6, 0, speed=1.0), item(6, 6)]))
    out(event="uploaded")
    plan = mission.download_mission()
    out(event="downloaded", n=len(plan.mission_items), lat=[i.latitude_deg for i in plan.mission_items])
    action.arm()
    out(event="armed", armed=wait(tel.armed, 10))
    t0 = time.monotonic()
    try:
        mission.start_mission()
    except MissionError as exc:
        out(event="start_failed", error=str(exc))
        from mavsdk.plugins.action import ActionError
        try:  # the sub frame: return_to_launch() is a mode change MAVSDK cannot translate either
            action.return_to_launch()
            out(event="rtl_ok")
        except ActionError as exc:
            out(event="rtl_failed", error=str(exc))
        sys.exit(0)
    out(event="start_acked", after_s=time.monotonic() - t0)
    progress, modes, deadline = [], [], time.monotonic() + 60
    def sample():
        p, mode = mission.mission_progress(), tel.flight_mode().name
        if not progress or progress[-1] != [p.current, p.total]:
            progress.append([p.current, p.total])
        if not modes or modes[-1] != mode:
            modes.append(mode)
    while time.monotonic() < deadline and not mission.is_mission_finished():
        sample()
        time.sleep(0.02)
    elapsed_s = time.monotonic() - t0
    sample()
    pos = tel.position()
    out(event="finished", finished=bool(mission.is_mission_finished()), elapsed_s=elapsed_s, progress=progress,
        flight_modes=modes, lat=pos.latitude_deg, lon=pos.longitude_deg)
    action.hold()
    wait(lambda: tel.flight_mode().name == "HOLD", 10)
    out(event="held", flight_mode=tel.flight_mode().name)
    action.disarm()
    out(event="disarmed", armed=not wait(lambda: not tel.armed(), 10))
""")


def run_client(port: int, timeout_s: float = 120.0) -> tuple[subprocess.CompletedProcess, dict]:
    client = subprocess.run(
        [sys.executable, "-c", CLIENT, str(port)], capture_output=True, text=True, timeout=timeout_s
    )
    events = {}
    for line in client.stdout.splitlines():
        if line.startswith("{"):
            e = json.loads(line)
            events[e["event"]] = e
    return client, events


@pytest.mark.parametrize("frame", ["copter", "rover"])
def test_mavsdk_mission_plugin_starts_and_finishes_a_mission(frame):
    pytest.importorskip("mavsdk", minversion="4.0")
    port = free_udp_port()
    sim = start_sim(port, "--frame", frame, "--time-scale", "2")
    try:
        client, events = run_client(port)
    finally:
        rc = stop_sim(sim)
    log = client.stdout + client.stderr[-3000:]
    assert client.returncode == 0, log
    assert events["discovered"]["vehicle"] == {"copter": "MULTICOPTER", "rover": "ROVER"}[frame]
    down = events["downloaded"]
    assert down["n"] == 3 and down["lat"][2] == pytest.approx(LAT0 + 6 / 111_195.0, abs=2e-7), log
    assert events["armed"]["armed"], log
    fin = events["finished"]
    # MAVSDK's reading of our heartbeat: the frame's AUTO number (copter 3, rover 10) is its MISSION mode.
    assert "MISSION" in fin["flight_modes"], log
    assert fin["finished"], log
    assert fin["progress"][-1] == [3, 3], log  # MAVSDK's progress reached the last item
    assert [2, 3] in fin["progress"], log  # ... after flying through the second
    north = (fin["lat"] - LAT0) * 111_195.0
    east = (fin["lon"] - LON0) * 111_195.0 * 0.7390
    assert north == pytest.approx(6.0, abs=1.2) and east == pytest.approx(6.0, abs=1.2), log
    assert events["held"]["flight_mode"] == "HOLD", log  # Action.hold(): copter LOITER 5, rover HOLD 4
    assert events["disarmed"]["armed"] is False, log
    assert rc == 0, sim.stderr.read() if sim.stderr else ""


def test_mavsdk_cannot_start_a_mission_on_the_default_sub_frame():
    """Why --frame exists: with MAV_TYPE_SUBMARINE, MAVSDK 4.1's start_mission() fails without sending."""
    pytest.importorskip("mavsdk", minversion="4.0")
    port = free_udp_port()
    sim = start_sim(port)
    try:
        client, events = run_client(port)
    finally:
        stop_sim(sim)
    assert events["discovered"]["vehicle"] == "SUBMARINE", client.stdout + client.stderr[-3000:]
    assert "start_failed" in events and "finished" not in events, client.stdout
    assert "rtl_failed" in events and "rtl_ok" not in events, client.stdout  # Action.return_to_launch() too
