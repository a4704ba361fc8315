"""The end-of-rehearsal summary, computed from what each process left in the mission folder.

Everything is read back from disk -- the vehicle's observations and labels,
the topside's requests and labels, the relay's final stats, the world's
interest map -- so the summary reports what actually happened across the
processes, not what one of them believed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vehicle.store import read_jsonl


def _link_stats(out: Path) -> dict:
    path = out / "link-stats.json"
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}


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
    correct = sum(bool(interest[cell_of[lab["image_id"]]]) == bool(lab["interesting"])
                  for lab in v_labels if lab["image_id"] in cell_of)
    link = _link_stats(out)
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
        "link": link,
        "exit_codes": exit_codes,
    }
    summary["ok"] = (steps > 0 and all(c == 0 for c in exit_codes.values()))
    summary["text"] = render(summary)
    return summary


def _fmt_link(link: dict) -> list[str]:
    """Lines about the link from the relay's final stats (see link/relay_core.py for every field)."""
    if not link.get("directions"):
        return ["  link: no stats file (the relay did not finish cleanly)"]
    lines = [f"  link {link.get('preset', '?')}: {link.get('elapsed_s', 0):.0f} s of mission time"]
    for direction, d in link["directions"].items():
        drops = d.get("drops", {})
        expired = sum(sum(reasons.values()) for reasons in d.get("expired_by_class", {}).values())
        lines.append(
            f"  {direction} ({d.get('from')} -> {d.get('to')}): {d['offered']['bytes']} B offered, "
            f"{d['sent']['bytes']} B on air, {d['delivered']['bytes']} B delivered "
            f"({d['delivered']['messages']}/{d['offered']['messages']} messages), "
            f"utilisation {100 * d.get('utilisation', 0):.1f}%, retransmissions {d.get('retransmissions', 0)}, "
            f"drops {sum(drops.values())} ({', '.join(f'{k} {v}' for k, v in drops.items() if v) or 'none'}), "
            f"expired {expired}, still queued {d.get('queued', 0)}")
    rejected = sum(side.get("total", 0) for side in link.get("rejected", {}).values())
    lines.append(f"  link rejected {rejected} malformed or misaddressed payloads")
    return lines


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
        *_fmt_link(s["link"]),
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
    fig, ax = plt.subplots(figsize=(6.4, 6.0), dpi=120)
    ax.imshow(interest.astype(float), origin="lower", cmap="Greys", vmin=0, vmax=1.6, alpha=0.9)
    ax.plot(path[:, 1], path[:, 0], color="tab:orange", lw=1.2, label="path")
    ax.plot(path[0, 1], path[0, 0], marker="*", ms=14, color="white", mec="black", ls="none", label="start")
    for obs in observations:
        if obs["image_id"] in labelled:
            ax.plot(obs["cell"][1], obs["cell"][0], marker="o", ms=5, ls="none",
                    color="tab:green" if labelled[obs["image_id"]] else "tab:red")
    ax.plot([], [], "o", color="tab:green", label="labelled interesting")
    ax.plot([], [], "o", color="tab:red", label="labelled not interesting")
    lo = np.maximum(path.min(0) - 12, 0)
    hi = np.minimum(path.max(0) + 12, np.array(interest.shape) - 1)
    ax.set_xlim(lo[1] - 0.5, hi[1] + 0.5)
    ax.set_ylim(lo[0] - 0.5, hi[0] + 0.5)
    ax.set_xlabel("east cell iy")
    ax.set_ylabel("north cell ix")
    ax.set_title(f"rehearsal path over the interest map (dark = interesting)\n{summary['steps']} steps, "
                 f"{summary['interesting_cells_visited']} interesting cells, "
                 f"{summary['labels_applied_onboard']} labels", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "path.png")
    plt.close(fig)
