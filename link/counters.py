"""The link's counters: per-direction tallies, the stats report, and adding them up across restarts.

Theory of operation
-------------------
Both the relay (:mod:`link.relay_core`) and a split-link side
(:mod:`link.split_core`) publish their counters as JSON on
``corobot/<m>/link/stats`` (:class:`StatsReport`) and keep them in
``counters.json`` across restarts. A restarted process gives its core the last
stats of the previous run; :func:`merge_stats` adds the new run's counts on
top: counts, bytes and airtime add up, queue depths, settings and times are the
current run's, lag statistics are pooled and utilisation is recomputed over the
whole mission (``elapsed_s``). :func:`with_extra` adds a shell's own counters
(callback errors, inbox drops) the same way.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping


@dataclass(frozen=True, slots=True)
class StatsReport:
    """The link's counters at ``at_s`` (JSON in ``payload``), for ``topics.link_stats``."""

    key: str
    at_s: float
    stats: dict[str, Any]
    payload: bytes


def stats_report(key: str, stats: dict[str, Any]) -> StatsReport:
    return StatsReport(key, stats["time_s"], stats, json.dumps(stats, allow_nan=False).encode())


@dataclass(slots=True)
class Lag:
    """How late deliveries were published after their arrival (scheduling delay), seconds."""

    n: int = 0
    total_s: float = 0.0
    max_s: float = 0.0

    def add(self, lag_s: float) -> None:
        self.n += 1
        self.total_s += lag_s
        self.max_s = max(self.max_s, lag_s)

    def as_dict(self) -> dict[str, float]:
        return {"n": self.n, "mean": self.total_s / self.n if self.n else 0.0, "max": self.max_s}


@dataclass(slots=True)
class DirectionCounts:
    """Per message class tallies of one direction."""

    offered_messages: dict[str, int] = field(default_factory=dict)
    offered_bytes: dict[str, int] = field(default_factory=dict)
    delivered_messages: dict[str, int] = field(default_factory=dict)
    delivered_bytes: dict[str, int] = field(default_factory=dict)
    acked: dict[str, int] = field(default_factory=dict)
    expired: dict[str, dict[str, int]] = field(default_factory=dict)
    lag: Lag = field(default_factory=Lag)

    def offered_dict(self) -> dict[str, Any]:
        return {
            "messages": sum(self.offered_messages.values()),
            "bytes": sum(self.offered_bytes.values()),
            "by_class": {
                c: {"messages": n, "bytes": self.offered_bytes[c]} for c, n in sorted(self.offered_messages.items())
            },
        }

    def delivered_dict(self) -> dict[str, Any]:
        return {
            "messages": sum(self.delivered_messages.values()),
            "bytes": sum(self.delivered_bytes.values()),
            "by_class": {
                c: {"messages": n, "bytes": self.delivered_bytes[c]} for c, n in sorted(self.delivered_messages.items())
            },
        }

    def expired_dict(self) -> dict[str, dict[str, int]]:
        return {c: dict(sorted(v.items())) for c, v in sorted(self.expired.items())}


def bump(counter: dict[str, int], key: str, n: int = 1) -> None:
    counter[key] = counter.get(key, 0) + n


def ratio(part: float, whole: float) -> float:
    return part / whole if whole > 0 else 0.0


#: Keys whose values are a state now (or a setting), not a count: a restart's value replaces the old one.
NOT_ADDITIVE = frozenset(
    {
        "mission_id",
        "preset",
        "time_s",
        "elapsed_s",
        "final",
        "half_duplex",
        "medium_utilisation",
        "utilisation",
        "bitrate_bps",
        "queue_depth",
        "queued",
        "acks_owed",
        "from",
        "to",
        "delivery_lag_s",
        "time_scale",
        "restarts",
        "side",
        "mode",
        "driver",
        "next_wire_id",
    }
)


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _sum_counts(base: Mapping[str, Any], current: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(current)
    for k, b in base.items():
        if k not in current:
            if k not in NOT_ADDITIVE:
                out[k] = b  # e.g. a message class seen only before the restart
            continue
        c = current[k]
        if k in NOT_ADDITIVE:
            continue
        if isinstance(b, Mapping) and isinstance(c, Mapping):
            out[k] = _sum_counts(b, c)
        elif is_number(b) and is_number(c):
            out[k] = b + c
    return out


def merge_stats(base: Mapping[str, Any], current: Mapping[str, Any]) -> dict[str, Any]:
    """Stats of a run after a restart (``current``) on top of the previous runs' (``base``).

    Counts, bytes and airtime add up; queue depths, settings and times are the current run's;
    lag statistics are pooled; utilisation is recomputed over the whole mission (``elapsed_s``).
    """
    out = _sum_counts(base, current)
    elapsed = float(current.get("elapsed_s", 0.0))
    dirs = out.get("directions", {})
    for name, d in dirs.items():
        b = base.get("directions", {}).get(name, {}).get("delivery_lag_s") or {}
        c = d.get("delivery_lag_s") or {}
        n_b, n_c = int(b.get("n", 0)), int(c.get("n", 0))
        total = b.get("mean", 0.0) * n_b + c.get("mean", 0.0) * n_c
        d["delivery_lag_s"] = {
            "n": n_b + n_c,
            "mean": total / (n_b + n_c) if n_b + n_c else 0.0,
            "max": max(b.get("max", 0.0), c.get("max", 0.0)),
        }
        if "airtime_s" in d:
            d["utilisation"] = ratio(d.get("airtime_s", 0.0), elapsed)
    if current.get("medium_utilisation") is not None:  # busy time before the restart + since, over the mission
        busy_before = (base.get("medium_utilisation") or 0.0) * float(base.get("elapsed_s", 0.0))
        out["medium_utilisation"] = current["medium_utilisation"] + ratio(busy_before, elapsed)
    return out


def with_extra(
    stats: dict[str, Any], base: Mapping[str, Any] | None, extra: Mapping[str, Any] | None
) -> dict[str, Any]:
    """``stats`` plus a shell's own counters ``extra``, each added to its value in ``base`` (the previous runs')."""
    if extra:
        base = base or {}
        stats.update(
            {
                k: (v + base[k] if k not in NOT_ADDITIVE and is_number(v) and is_number(base.get(k)) else v)
                for k, v in extra.items()
            }
        )
    return stats


# ---------------------------------------------------------------- the counters file
def link_record(
    process: str, mission: str, stats: Mapping[str, Any], *, mission_start_s: float | None, side: str | None = None
) -> dict[str, Any]:
    """The link's ``counters.json`` in the schema every process writes (shared/counters_file.py).

    ``counters`` is the whole stats report (already added up across restarts by :func:`merge_stats`, so no
    base is added here); ``refused`` and ``dropped`` repeat what a reader wants without knowing the report's
    layout: payloads the endpoint rejected per side and reason, what the key filter stopped, and inbox
    overflow / callback errors. ``extra`` keeps what a restart resumes from."""
    from corobot.shared.counters_file import make_record, utc_now

    rejected = stats.get("rejected") or {}
    refused = {
        "rejected": {s: dict((r or {}).get("by_reason") or {}) for s, r in rejected.items()},
        "filtered": dict(stats.get("filtered") or {}),
    }
    dropped = {
        k: stats[k]
        for k in ("inbox_dropped", "callback_errors", "publish_errors", "port_write_errors")
        if is_number(stats.get(k))
    }
    return make_record(
        process,
        mission,
        float(stats.get("time_s", 0.0)),
        utc_now(),
        restarts=int(stats.get("restarts", 0)) if is_number(stats.get("restarts")) else 0,
        counters=stats,
        refused=refused,
        dropped=dropped,
        extra={"mission_start_s": mission_start_s, "side": side},
    )


def link_counters(saved: Any) -> dict[str, Any] | None:
    """What a restart resumes from a saved ``counters.json``: {"mission", "side", "stats", "mission_start_s"},
    or None if it is not a link's. Reads the schema above and the one before it ({"mission_id", "stats"})."""
    if not isinstance(saved, dict):
        return None
    if isinstance(saved.get("counters"), dict) and isinstance(saved.get("extra"), dict):
        extra = saved["extra"]
        return {
            "mission": saved.get("mission"),
            "side": extra.get("side"),
            "stats": saved["counters"],
            "mission_start_s": extra.get("mission_start_s"),
        }
    if isinstance(saved.get("stats"), dict):
        return {
            "mission": saved.get("mission_id"),
            "side": saved.get("side"),
            "stats": saved["stats"],
            "mission_start_s": saved.get("mission_start_s"),
        }
    return None
