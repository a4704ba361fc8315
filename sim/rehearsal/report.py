"""The end-of-rehearsal summary, computed from what each process left in the mission folder.

Everything is read back from disk -- the vehicle's observations and labels,
the topside's requests and labels, the relay's final stats, every process's
counters file (``counters.json``, shared/counters_file.py: what it refused and
dropped over the whole mission, restarts included), the world's interest
map -- so the summary reports what actually happened across the
processes, not what one of them believed.

Two figures are worth a word. A label's round trip is the mission time from the
vehicle sending the request (its requests.jsonl) to the label being applied onboard
(its labels.jsonl): the delay the paper calls the labelling period. The link's
queue losses are split by what they mean: in a newest-first queue (heartbeats,
telemetry, status, label requests) an overflow is a message *superseded* by a newer
one of its kind -- the queue works as designed -- while TTL expiries, given-up
retries and FIFO overflows are messages lost.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from corobot.vehicle.store import read_jsonl

#: Where each process of a rehearsal keeps its counters file (shared/counters_file.py), in the mission folder.
COUNTERS_FILES = {
    "vehicle": "vehicle/counters.json",
    "topside": "topside/counters.json",
    "link": "link/counters.json",
    "sim": "sim-counters.json",
    "camera": "camera/counters.json",
}


def process_counters(out: Path) -> dict[str, dict]:
    """Each process's counters file in mission folder ``out`` (only those there and readable), by process."""
    from corobot.shared.counters_file import read_counters

    found = {}
    for name, rel in COUNTERS_FILES.items():
        data = read_counters(out / rel)
        if data is not None:
            found[name] = data
    return found


def total(section) -> int:
    """Every count in a counters-file section (nested dicts summed), e.g. all a process refused."""
    if isinstance(section, dict):
        return sum(total(v) for v in section.values())
    return int(section) if isinstance(section, (int, float)) and not isinstance(section, bool) else 0


def _link_stats(out: Path, counters: dict[str, dict] | None = None) -> dict:
    """The relay's final stats: its --stats-file, else the counters it saved (a relay killed before the end)."""
    path = out / "link-stats.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        link = (counters or {}).get("link")
        return dict(link["counters"]) if link else {}


def refusals_summary(counters: dict[str, dict]) -> dict[str, dict[str, int]]:
    """Per process: what it refused and dropped over the whole mission, totals (the report's line)."""
    return {
        name: {"refused": total(c["refused"]), "dropped": total(c["dropped"]), "restarts": c["restarts"]}
        for name, c in counters.items()
    }


def label_round_trips_s(requests: list[dict], labels: list[dict]) -> list[float]:
    """Mission seconds from each applied label's request (the latest sent before it) to its application."""
    sent: dict[int, list[float]] = {}
    for r in requests:
        sent.setdefault(r["image_id"], []).append(float(r["stamp_s"]))
    trips = []
    for lab in labels:
        applied = lab.get("applied_s")
        if applied is None:
            continue
        before = [t for t in sent.get(lab["image_id"], ()) if t <= applied]
        if before:
            trips.append(float(applied) - max(before))
    return trips


def _round_trip_summary(trips: list[float]) -> dict:
    if not trips:
        return {"n": 0, "median_s": None, "max_s": None}
    return {"n": len(trips), "median_s": float(np.median(trips)), "max_s": float(max(trips))}


def summarise(out: Path, exit_codes: dict[str, int]) -> dict:
    world = np.load(out / "world.npz", allow_pickle=False)
    interest = world["interest"]
    observations = read_jsonl(out / "vehicle" / "observations.jsonl")
    cells = {tuple(r["cell"]) for r in observations}
    interesting = sum(bool(interest[c]) for c in cells)
    steps = len(observations)
    v_requests = read_jsonl(out / "vehicle" / "requests.jsonl")
    v_labels = read_jsonl(out / "vehicle" / "labels.jsonl")
    t_requests = read_jsonl(out / "topside" / "requests.jsonl")
    t_labels = read_jsonl(out / "topside" / "labels.jsonl")
    cell_of = {r["image_id"]: tuple(r["cell"]) for r in observations}
    correct = sum(
        bool(interest[cell_of[lab["image_id"]]]) == bool(lab["interesting"])
        for lab in v_labels
        if lab["image_id"] in cell_of
    )
    counters = process_counters(out)
    link = _link_stats(out, counters)
    summary = {
        "steps": steps,
        "interesting_cells_visited": interesting,
        "reward_rate": interesting / steps if steps else 0.0,
        "lawnmower_free_fraction_interesting": float(interest.mean()),
        "requests_sent_by_vehicle": len(v_requests),
        "requests_received_topside": len(t_requests),
        "labels_sent_topside": len(t_labels),
        "labels_applied_onboard": len(v_labels),
        "labels_matching_truth": correct,
        "label_round_trip": _round_trip_summary(label_round_trips_s(v_requests, v_labels)),
        "link": link,
        "refused_and_dropped": refusals_summary(counters),
        "exit_codes": exit_codes,
    }
    summary["ok"] = steps > 0 and all(c == 0 for c in exit_codes.values())
    summary["text"] = render(summary)
    return summary


def queue_losses(d: dict) -> tuple[dict[str, int], dict[str, int]]:
    """(superseded per class, lost per reason) of one direction's ``expired_by_class``: an overflow of a
    newest-first queue is a message replaced by a newer one of its kind; anything else is lost."""
    from corobot.link.presets import DEFAULT_QUEUES

    superseded: dict[str, int] = {}
    lost: dict[str, int] = {}
    for cls, reasons in d.get("expired_by_class", {}).items():
        newest_first = cls in DEFAULT_QUEUES and DEFAULT_QUEUES[cls].order == "newest_first"
        for reason, n in reasons.items():
            if not n:
                continue
            if reason == "overflow" and newest_first:
                superseded[cls] = superseded.get(cls, 0) + n
            else:
                lost[f"{cls} {reason}"] = lost.get(f"{cls} {reason}", 0) + n
    return superseded, lost


def _fmt_link(link: dict) -> list[str]:
    """Lines about the link from the relay's final stats (see link/relay_core.py for every field)."""
    if not link.get("directions"):
        return ["  link: no stats file (the relay did not finish cleanly)"]
    lines = [f"  link {link.get('preset', '?')}: {link.get('elapsed_s', 0):.0f} s of mission time"]
    for direction, d in link["directions"].items():
        superseded, lost = queue_losses(d)
        lines.append(
            f"  {direction} ({d.get('from')} -> {d.get('to')}): {d['offered']['bytes']} B offered, "
            f"{d['sent']['bytes']} B on air, {d['delivered']['bytes']} B delivered "
            f"({d['delivered']['messages']}/{d['offered']['messages']} messages), "
            f"utilisation {100 * d.get('utilisation', 0):.1f}%, retransmissions {d.get('retransmissions', 0)}, "
            f"lost {sum(lost.values())} ({', '.join(f'{k} {v}' for k, v in lost.items()) or 'none'}), "
            f"superseded by a newer one {sum(superseded.values())} "
            f"({', '.join(f'{k} {v}' for k, v in superseded.items()) or 'none'}), still queued {d.get('queued', 0)}"
        )
    rejected = sum(side.get("total", 0) for side in link.get("rejected", {}).values())
    lines.append(f"  link rejected {rejected} malformed or misaddressed payloads")
    return lines


def _fmt_refusals(by_process: dict) -> str:
    if not by_process:
        return "  refused / dropped: no counters files"
    return "  refused / dropped (counters.json): " + ", ".join(
        f"{name} {c['refused']}/{c['dropped']}" + (f" over {c['restarts'] + 1} runs" if c["restarts"] else "")
        for name, c in by_process.items()
    )


def _fmt_round_trip(rt: dict) -> str:
    if not rt.get("n"):
        return "  label round trip (request sent -> label applied onboard): no label came back"
    return (
        f"  label round trip (request sent -> label applied onboard): median {rt['median_s']:.1f} s, "
        f"max {rt['max_s']:.1f} s of mission time over {rt['n']} labels"
    )


def render(s: dict) -> str:
    lines = [
        "rehearsal summary",
        f"  steps: {s['steps']}; interesting cells visited: {s['interesting_cells_visited']} "
        f"(reward rate {s['reward_rate']:.3f}/step; {100 * s['lawnmower_free_fraction_interesting']:.0f}% "
        "of the map is interesting)",
        f"  label requests: {s['requests_sent_by_vehicle']} sent by the vehicle, "
        f"{s['requests_received_topside']} received topside",
        f"  labels: {s['labels_sent_topside']} sent topside, {s['labels_applied_onboard']} applied onboard "
        f"({s['labels_matching_truth']} match the true interest map)",
        _fmt_round_trip(s.get("label_round_trip", {})),
        *_fmt_link(s["link"]),
        _fmt_refusals(s.get("refused_and_dropped", {})),
        "  exit codes: " + ", ".join(f"{k}={v}" for k, v in s["exit_codes"].items()),
    ]
    return "\n".join(lines)


def write_report(out: Path, summary: dict) -> None:
    (out / "summary.json").write_text(json.dumps({k: v for k, v in summary.items() if k != "text"}, indent=2) + "\n")
    observations = read_jsonl(out / "vehicle" / "observations.jsonl")
    if not observations:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = np.load(out / "world.npz", allow_pickle=False)
    interest = world["interest"]
    path = np.array([r["cell"] for r in observations])
    labelled = {r["image_id"]: r["interesting"] for r in read_jsonl(out / "vehicle" / "labels.jsonl")}
    c = float(world["cell_size_m"]) if "cell_size_m" in world.files else 1.0
    nx, ny = interest.shape
    fig, ax = plt.subplots(figsize=(8.4, 6.0), dpi=120)
    # the whole map, in metres: cell (ix, iy) is centred at north ix * c, east iy * c (x east, y north)
    ax.imshow(
        interest.astype(float),
        origin="lower",
        cmap="Greys",
        vmin=0,
        vmax=1.6,
        alpha=0.9,
        extent=(-c / 2, (ny - 0.5) * c, -c / 2, (nx - 0.5) * c),
    )
    east, north = path[:, 1] * c, path[:, 0] * c
    ax.plot(east, north, color="tab:orange", lw=1.2, label="path")
    ax.plot(east[0], north[0], marker="*", ms=14, color="white", mec="black", ls="none", label="start")
    ax.plot(east[-1], north[-1], marker="s", ms=9, color="tab:orange", mec="black", ls="none", label="end")
    for obs in observations:
        if obs["image_id"] in labelled:
            ax.plot(
                obs["cell"][1] * c,
                obs["cell"][0] * c,
                marker="o",
                ms=5,
                ls="none",
                color="tab:green" if labelled[obs["image_id"]] else "tab:red",
            )
    ax.plot([], [], "o", color="tab:green", label="labelled interesting")
    ax.plot([], [], "o", color="tab:red", label="labelled not interesting")
    ax.set_xlim(-c / 2, (ny - 0.5) * c)
    ax.set_ylim(-c / 2, (nx - 0.5) * c)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(
        f"rehearsal path over the interest map (dark = interesting)\n{summary['steps']} steps, "
        f"{summary['interesting_cells_visited']} interesting cells, "
        f"{summary['labels_applied_onboard']} labels",
        fontsize=9,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)  # beside the map
    fig.tight_layout()
    fig.savefig(out / "path.png")
    plt.close(fig)
