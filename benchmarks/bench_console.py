"""What one poll of the operator console costs: ``python benchmarks/bench_console.py``.

The page fetches ``/api/state`` every second. This fills a console as a long
dive would (Telemetry every mission second for ``--hours``, a label request
every ``--request-every-s``, each labelled and acknowledged but the last two)
and prints, per poll: the JSON size, the time to build it (``state_json``, under
the lock the station's loop also takes) and the time of a whole HTTP GET on
loopback, with the track's point count and the station-thread cost of one
``observe(Telemetry)``.
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from PIL import Image  # noqa: E402

from corobot.shared.messages import Ack, LabelRequest, Telemetry  # noqa: E402
from corobot.topside.web import WebOperator  # noqa: E402

M = "bench"


def jpeg() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (32, 32), (90, 120, 60)).save(buf, format="JPEG", quality=50)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hours", type=float, default=6.0, help="mission hours of telemetry, 1 Hz (default 6)")
    p.add_argument("--request-every-s", type=float, default=60.0, help="a label request every S (default 60)")
    p.add_argument("--polls", type=int, default=50, help="polls timed (default 50)")
    args = p.parse_args(argv)
    n = int(args.hours * 3600)
    thumb = jpeg()
    with tempfile.TemporaryDirectory() as tmp:
        op = WebOperator(Path(tmp) / "images", port=0, undo_grace_s=0)
        with op:
            t_obs = []
            iid = 0
            for s in range(n):
                north, east = 100 + 80 * ((s // 600) % 2 and 1 - (s % 600) / 600 or (s % 600) / 600), (s // 600) * 2.0
                msg = Telemetry(
                    mission_id=M,
                    stamp_s=s,
                    north_m=north,
                    east_m=east,
                    depth_m=10.0,
                    heading_rad=0.0,
                    mission_step=s,
                    reward_collected=0,
                    reward_estimated=0.0,
                    labels_known=iid,
                    queries_pending=1,
                    queue_depth=0,
                    state="running",
                    autopilot_ok=True,
                )
                t0 = time.perf_counter()
                op.observe(msg, float(s))
                t_obs.append(time.perf_counter() - t0)
                if s % int(args.request_every_s) == 0:
                    iid += 1
                    op.ask(
                        LabelRequest(
                            mission_id=M,
                            image_id=iid,
                            stamp_s=s,
                            north_m=north,
                            east_m=east,
                            cell_ix=1,
                            cell_iy=1,
                            jpeg=thumb,
                            selector="regret",
                            utility=0.01,
                            rank_of=50,
                        ),
                        float(s),
                    )
                    if iid > 2:
                        op.answer(iid - 2, bool(iid % 3))
                        op.poll(float(s))
                        op.observe(Ack(mission_id=M, acked_type="Label", acked_id=iid - 2, stamp_s=s), float(s))
            build, get = [], []
            for _ in range(args.polls):
                t0 = time.perf_counter()
                body = json.dumps(op.state_json()).encode()
                build.append(time.perf_counter() - t0)
                req = urllib.request.Request(op.url + "api/state", headers={"Authorization": f"Bearer {op.token}"})
                t0 = time.perf_counter()
                with urllib.request.urlopen(req, timeout=10) as resp:
                    resp.read()
                get.append(time.perf_counter() - t0)
            track = len(op.view.track)
    print(f"console poll after {args.hours:g} h at 1 Hz telemetry ({n} reports, {iid} images, track {track} points):")
    print(f"  /api/state JSON        {len(body) / 1024:8.1f} KiB")
    print(f"  state_json + dumps     {statistics.median(build) * 1e3:8.2f} ms median ({args.polls} polls)")
    print(f"  HTTP GET on loopback   {statistics.median(get) * 1e3:8.2f} ms median")
    print(
        f"  observe(Telemetry)     {statistics.median(t_obs) * 1e6:8.2f} us median, "
        f"{max(t_obs) * 1e3:.2f} ms worst (station thread)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
