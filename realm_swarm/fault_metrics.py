"""Fault acceptance numbers from a run directory's ``metrics.jsonl`` records (pure, no I/O).

Used by the fault tests and to report the fault runs: whether a subset of the team is
truly connected tick by tick, and how long after a fault the robots' lambda2 estimates
come back to the centralized value of the A_ij they report.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

Record = dict[str, Any]


def team_connected(record: Record, team: Iterable[int]) -> bool:
    """Whether the true edges among ``team`` alone connect it (True for fewer than two robots)."""
    members = set(team)
    if len(members) < 2:
        return True
    adj: dict[int, set[int]] = {i: set() for i in members}
    for i, j in record["true_edges"]:
        if i in members and j in members:
            adj[i].add(j)
            adj[j].add(i)
    start = min(members)
    seen, todo = {start}, [start]
    while todo:
        for j in adj[todo.pop()] - seen:
            seen.add(j)
            todo.append(j)
    return seen == members


def estimates_agree(record: Record, team: Iterable[int], rel_tol: float) -> bool:
    """Every robot of ``team`` (and only they) reports a trusted lambda2 within ``rel_tol`` of the centralized value.

    The centralized value is ``weighted_lambda2``, of the A_ij the reporting robots send.
    """
    members = {str(i) for i in team}
    est = record.get("lambda2_est") or {}
    lam = record.get("weighted_lambda2")
    if set(est) != members or lam is None or lam <= 0.0:
        return False
    trusted = record.get("trusted") or {}
    return all(trusted.get(i) and abs(est[i] - lam) <= rel_tol * lam for i in members)


def first_agreement_s(records: Sequence[Record], after_s: float, team: Iterable[int], rel_tol: float) -> float | None:
    """Sim time [s] from ``after_s`` to the first tick on which the estimates of ``team`` agree (``estimates_agree``).

    None if they never do. Unlike ``reconvergence_s`` a later lapse does not count: in motion the
    estimate can leave the band for a few ticks without any fault (when lambda2 and lambda3 of a
    changing graph cross, the iterate needs several periods to turn to the new v2).
    """
    members = list(team)
    for rec in records:
        if rec["t"] >= after_s and estimates_agree(rec, members, rel_tol):
            return float(rec["t"] - after_s)
    return None


def reconvergence_s(records: Sequence[Record], after_s: float, team: Iterable[int], rel_tol: float) -> float | None:
    """Sim time [s] from ``after_s`` until the estimates of ``team`` agree on every later tick.

    Agreement as in ``estimates_agree``; None if they never settle.
    """
    members = list(team)
    settled: float | None = None
    for rec in records:
        if rec["t"] < after_s:
            continue
        if estimates_agree(rec, members, rel_tol):
            settled = rec["t"] if settled is None else settled
        else:
            settled = None
    return None if settled is None else settled - after_s


def max_peer_age_s(records: Sequence[Record], peer: int, from_s: float = 0.0, until_s: float = float("inf")) -> float:
    """Oldest state of ``peer`` any robot's command could use on ticks in [from_s, until_s) [s, sim time]."""
    key = str(peer)
    ages = [
        ages_of[key]
        for rec in records if from_s <= rec["t"] < until_s
        for ages_of in (rec.get("peer_age_s") or {}).values() if key in ages_of
    ]
    return max(ages, default=0.0)
