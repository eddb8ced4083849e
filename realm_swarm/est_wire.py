"""Wire form of the estimator's variables (``EstimatorVars``), shared by the ``state`` and ``est`` messages.

Decoding runs for every estimator round from every neighbour (42 times a tick for a robot with
6 neighbours in the sync exchange), so the checks run on Python tuples, and the parts that are
flooded unchanged (period results, the sender's A row, the table, the drifts) are answered from a
small cache. Scalar fields take one combined test when they are what a well-formed sender puts
there; anything else goes through the ``wire`` getters, which convert it or raise naming the field.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from realm_swarm.estimator import MAX_RESULTS, MAX_REUSED, EstimatorVars, PeriodResult, Terms, make_vars
from realm_swarm.messages import MAX_ROBOTS
from realm_swarm.wire import DecodeError, get_float, get_int


def vars_to_wire(v: EstimatorVars) -> dict[str, Any]:
    """Wire form of estimator variables: the table as uint16 ids and float64 (K, 6) terms."""
    ids = sorted(v.table)
    terms = [x for i in ids for x in v.table[i]]
    if len(terms) != 6 * len(ids):
        raise ValueError(f"est.table: every robot's terms must be 6 numbers, got {len(terms)} for {len(ids)}")
    out: dict[str, Any] = {
        "robot_id": v.robot_id, "epoch": v.epoch, "round": v.round, "x": v.x,
        "table_ids": struct.pack(f"<{len(ids)}H", *ids), "table_terms": struct.pack(f"<{len(terms)}d", *terms),
        "row": None, "gen": v.gen, "table_period": v.table_period, "table_gen": v.table_gen,
        "degree": v.degree, "drifts": b"".join([_DRIFT.pack(p, d) for p, d in v.drifts]),
        "results": b"".join([_result_bytes(r) for r in v.results]),
    }
    if v.row is not None:
        row_ids = sorted(v.row)
        out["row"] = [struct.pack(f"<{len(row_ids)}H", *row_ids),
                      struct.pack(f"<{len(row_ids)}d", *map(v.row.__getitem__, row_ids))]
    return out


_RESULT_FORMAT = "<2q8d"
"""One period result on the wire: period, base generation, mean, max |x - mean|, |x - mean|^2, lambda2,
residual (+inf: collapsed), top and least weighted degree, values reused."""
_RESULT = struct.Struct(_RESULT_FORMAT)
_RESULT_SIZE = _RESULT.size
_OLD_RESULT = struct.Struct("<2q7d")
"""An older sender's result: without the reused count (taken as 1: unknown, so no momentum)."""


def _result_bytes(r: PeriodResult) -> bytes:
    """A period result's wire form, packed once per result object and kept on it.

    A robot sends its newest results in every round of several periods, the same objects each
    time (its own, or those taken from a neighbour: decoded ones carry the bytes they came in).
    """
    raw: bytes | None = r.__dict__.get("_wire")
    if raw is None:
        raw = _RESULT.pack(r.period, r.base_gen, r.mean, r.max_dev, r.norm2, r.lambda2, r.residual, r.top_degree,
                           r.min_degree, r.reused)
        object.__setattr__(r, "_wire", raw)
    return raw


_PARSED_CACHE = 256
"""Distinct packed results / weight rows / tables / drifts a decoder remembers (``_parse_results``,
``_parse_row``, ``_parse_table``, ``_parse_drifts``)."""
_results_seen: dict[bytes, tuple[PeriodResult, ...]] = {}
_drifts_seen: dict[bytes, tuple[tuple[int, float], ...]] = {}
_rows_seen: dict[tuple[bytes, bytes], dict[int, float]] = {}
_tables_seen: dict[tuple[bytes, bytes], dict[int, Terms]] = {}


def _remember(cache: dict[Any, Any], raw: Any, value: Any) -> None:
    if len(cache) >= _PARSED_CACHE:
        cache.clear()
    cache[raw] = value


def _parse_results(k: str, raw: Any) -> tuple[PeriodResult, ...]:
    """Flooded period results: at most ``MAX_RESULTS``, each checked field by field.

    The same packed results reach a robot from every neighbour, round after round (they are
    flooded): bytes already validated are answered from a small cache (the parse is pure).
    """
    if raw is None:
        return ()
    if isinstance(raw, bytes) and (hit := _results_seen.get(raw)) is not None:
        return hit
    layout = _RESULT
    if isinstance(raw, bytes) and raw and len(raw) % _RESULT_SIZE and not len(raw) % _OLD_RESULT.size:
        layout = _OLD_RESULT
    if not isinstance(raw, bytes) or len(raw) % layout.size or len(raw) > MAX_RESULTS * layout.size:
        raise DecodeError(f"{k}.results: expected at most {MAX_RESULTS} packed results of {_RESULT_SIZE} bytes")
    out = []
    for at, fields in enumerate(layout.iter_unpack(raw)):
        period, base, mean, dev, norm2, lam, residual, degree, least, *rest = fields
        reused = rest[0] if rest else 1.0
        ok = (0 <= period <= 2**62 and -1 <= base < period and abs(mean) <= 1e150 and 0.0 <= dev <= 1e150
              and 0.0 <= norm2 <= 1e300 and 0.0 <= lam <= 1e6 and residual >= 0.0
              and 0.0 <= least <= degree <= MAX_ROBOTS and 0.0 <= reused <= MAX_ROBOTS * MAX_REUSED)
        if not ok:  # NaN fails every comparison
            raise DecodeError(f"{k}.results: a field is NaN, infinite or out of range (period {period})")
        result = PeriodResult(period, base, mean, dev, norm2, lam, residual, degree, least, reused)
        if layout is _RESULT:
            object.__setattr__(result, "_wire", raw[at * _RESULT_SIZE:(at + 1) * _RESULT_SIZE])
        out.append(result)
    if len({r.period for r in out}) != len(out):
        raise DecodeError(f"{k}.results: periods must be distinct")
    parsed = tuple(out)
    _remember(_results_seen, raw, parsed)
    return parsed


def vars_from_wire(k: str, d: Any) -> EstimatorVars:
    """Validate the wire form of estimator variables (``k`` names the field in errors).

    Tables hold a few dozen numbers, so the checks run on Python tuples: numpy's per-call
    overhead made this decoder the largest part of a control step (42 decodes per tick).
    """
    if not isinstance(d, dict):
        raise DecodeError(f"{k}: expected a map")
    raw_ids, raw_terms = d.get("table_ids"), d.get("table_terms")
    hit = _tables_seen.get((raw_ids, raw_terms)) if type(raw_ids) is bytes and type(raw_terms) is bytes else None
    table = dict(hit) if hit is not None else _parse_table(k, raw_ids, raw_terms)
    robot_id, epoch, round_index, x = _round_header(k, d)
    row = _parse_row(k, d.get("row"))
    gen, table_period, table_gen = _generations(k, d)
    return make_vars(robot_id, epoch, round_index, x, table, row, gen, table_period, table_gen,
                     _parse_results(k, d.get("results")), _optional_degree(k, d),
                     _parse_drifts(k, d.get("drifts", b"")))


def _round_header(k: str, d: dict[str, Any]) -> tuple[int, int, int, float]:
    """robot_id, epoch, round and x: one test for well-formed values, else the getters (which raise)."""
    robot_id, epoch, round_index, x = d.get("robot_id"), d.get("epoch"), d.get("round"), d.get("x")
    if (type(robot_id) is int and 0 <= robot_id < MAX_ROBOTS and type(epoch) is int and 0 <= epoch <= 2**62
            and type(round_index) is int and 0 <= round_index <= 2**62
            and type(x) is float and -1e150 <= x <= 1e150):  # NaN and inf fail the range
        return robot_id, epoch, round_index, x
    return (get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1), get_int(k, d, "epoch", 0, 2**62),
            get_int(k, d, "round", 0, 2**62), get_float(k, d, "x", -1e150, 1e150))


def _generations(k: str, d: dict[str, Any]) -> tuple[int, int, int]:
    """gen, table_period and table_gen (each in [-1, 2^62], absent: -1): one test for well-formed values."""
    gen, period, table_gen = d.get("gen", -1), d.get("table_period", -1), d.get("table_gen", -1)
    if (type(gen) is int and -1 <= gen <= 2**62 and type(period) is int and -1 <= period <= 2**62
            and type(table_gen) is int and -1 <= table_gen <= 2**62):
        return gen, period, table_gen
    return _optional_int(k, d, "gen"), _optional_int(k, d, "table_period"), _optional_int(k, d, "table_gen")


def _optional_degree(k: str, d: dict[str, Any]) -> float:
    """The sender's weighted degree: -1 (none yet, or absent: an older sender) or in [0, MAX_ROBOTS]."""
    value = d.get("degree", -1.0)
    if type(value) is float and (value == -1.0 or 0.0 <= value <= MAX_ROBOTS):
        return value
    degree = get_float(k, {"degree": value}, "degree", -1.0, float(MAX_ROBOTS))  # raises, naming what is wrong
    if degree != -1.0 and degree < 0.0:
        raise DecodeError(f"{k}.degree: {degree} is neither -1 (none) nor in [0, {MAX_ROBOTS}]")
    return degree


_DRIFT_FORMAT = "<qd"
"""One flooded drift on the wire: snapshot period, sum_j |A_kj - A_kj(snapshot)|."""
_DRIFT = struct.Struct(_DRIFT_FORMAT)
_DRIFT_SIZE = _DRIFT.size
MAX_DRIFTS = 4
MAX_DRIFT = 2.0 * MAX_ROBOTS * MAX_ROBOTS


def _parse_drifts(k: str, raw: Any) -> tuple[tuple[int, float], ...]:
    """(period, drift) pairs: at most ``MAX_DRIFTS``, periods distinct and >= 0, drifts in [0, MAX_DRIFT].

    Flooded like the results (measured: 85 % of the drifts a robot hears are bytes it has
    already checked), so cached like them.
    """
    if type(raw) is bytes and (hit := _drifts_seen.get(raw)) is not None:
        return hit
    if not isinstance(raw, bytes) or len(raw) % _DRIFT_SIZE or len(raw) > MAX_DRIFTS * _DRIFT_SIZE:
        raise DecodeError(f"{k}.drifts: expected at most {MAX_DRIFTS} packed (period, drift) pairs")
    out = tuple(_DRIFT.iter_unpack(raw))
    if any(not (0 <= p <= 2**62 and 0.0 <= d <= MAX_DRIFT) for p, d in out):  # NaN fails
        raise DecodeError(f"{k}.drifts: a period is negative or a drift is not in [0, {MAX_DRIFT}]")
    if len({p for p, _ in out}) != len(out):
        raise DecodeError(f"{k}.drifts: periods must be distinct")
    _remember(_drifts_seen, raw, out)
    return out


def _parse_table(k: str, raw_ids: Any, raw_terms: Any) -> dict[int, Terms]:
    """The flooded snapshot table: uint16 ids and (K, 6) float64 terms, checked; remembered by its bytes.

    An older sender's (K, 5) terms (without the reused count) are read with a count of 1 (unknown).

    A period's table is the same in most rounds and from most neighbours (measured: 7 distinct
    tables in the 42 estimator messages of a tick, 7 robots), so a table already validated is
    answered from a small cache (a copy: the receiver's dict is its own).
    """
    if not isinstance(raw_ids, bytes) or len(raw_ids) % 2 or len(raw_ids) > 2 * MAX_ROBOTS:
        raise DecodeError(f"{k}.table_ids: expected at most {MAX_ROBOTS} uint16 ids")
    n = len(raw_ids) // 2
    if not isinstance(raw_terms, bytes) or len(raw_terms) not in (48 * n, 40 * n):
        raise DecodeError(f"{k}.table_terms: expected {n} rows of 6 float64")
    ids = _distinct_ids(f"{k}.table_ids", raw_ids)
    rows: tuple[Terms, ...]
    if len(raw_terms) == 48 * n:
        rows = tuple(_TERMS.iter_unpack(raw_terms))
    else:
        rows = tuple((x, x2, xlx, lx2, degree, 1.0) for x, x2, xlx, lx2, degree in _OLD_TERMS.iter_unpack(raw_terms))
    if not all(map(_terms_in_range, rows)):
        if not all(map(math.isfinite, struct.unpack(f"<{len(raw_terms) // 8}d", raw_terms))):
            raise DecodeError(f"{k}.table_terms: contains NaN or inf")
        raise DecodeError(
            f"{k}.table_terms: a term is outside its range (x^2, (L x)^2 >= 0; degree <= {MAX_ROBOTS};"
            f" reused in [0, {MAX_REUSED:.0f}])")
    table: dict[int, Terms] = dict(zip(ids, rows, strict=True))
    _remember(_tables_seen, (raw_ids, raw_terms), table)
    return dict(table)


_TERMS = struct.Struct("<6d")
"""One robot's snapshot terms on the wire (``Terms``)."""
_OLD_TERMS = struct.Struct("<5d")
"""An older sender's terms: without the reused count."""


def _terms_in_range(terms: Terms) -> bool:
    """Whether one robot's terms are in range (NaN fails every comparison).

    x in [-1e150, 1e150], x^2 in [0, 1e300], x L x in [-1e300, 1e300], (L x)^2 in [0, 1e300],
    weighted degree in [0, MAX_ROBOTS], reused in [0, MAX_REUSED].

    Row by row from ``Struct.iter_unpack`` rather than min and max of the flat table's columns:
    a new table parsed in 3.0 us instead of 5.5 (7 robots) and 8.6 instead of 12.5 (16, measured).
    """
    x, x2, xlx, lx2, degree, reused = terms
    return (-1e150 <= x <= 1e150 and 0.0 <= x2 <= 1e300 and -1e300 <= xlx <= 1e300 and 0.0 <= lx2 <= 1e300
            and 0.0 <= degree <= MAX_ROBOTS and 0.0 <= reused <= MAX_REUSED)


def _optional_int(k: str, d: dict[str, Any], name: str) -> int:
    """An integer field in [-1, 2^62] that may be absent (-1: none)."""
    value = d.get(name, -1)
    if type(value) is int and -1 <= value <= 2**62:
        return value
    return get_int(k, {name: value}, name, -1, 2**62)  # raises, naming what is wrong


def _distinct_ids(k: str, raw: bytes) -> tuple[int, ...]:
    """Little-endian uint16 robot ids, each below ``MAX_ROBOTS`` and none repeated."""
    ids: tuple[int, ...] = struct.unpack(f"<{len(raw) // 2}H", raw)
    if (ids and max(ids) >= MAX_ROBOTS) or len(set(ids)) != len(ids):
        raise DecodeError(f"{k}: ids must be distinct and below {MAX_ROBOTS}")
    return ids


def _parse_row(k: str, raw: Any) -> dict[int, float] | None:
    """The sender's A row (ids, weights); repeated in every round of a tick, so cached like the results."""
    if raw is None:
        return None
    if isinstance(raw, list) and len(raw) == 2 and isinstance(raw[0], bytes) and isinstance(raw[1], bytes):
        hit = _rows_seen.get((raw[0], raw[1]))
        if hit is not None:
            return dict(hit)
    if not (isinstance(raw, list) and len(raw) == 2 and all(isinstance(b, bytes) for b in raw)):
        raise DecodeError(f"{k}.row: expected [uint16 ids, float64 weights] or nil")
    if len(raw[0]) % 2 or len(raw[0]) > 2 * MAX_ROBOTS or len(raw[1]) != 4 * len(raw[0]):
        raise DecodeError(f"{k}.row: ids and weights do not match (at most {MAX_ROBOTS})")
    ids = _distinct_ids(f"{k}.row", raw[0])
    w = struct.unpack(f"<{len(ids)}d", raw[1])
    if not all(0.0 <= x <= 1e6 for x in w):
        raise DecodeError(f"{k}.row: weights must be finite and in [0, 1e6]")
    row = dict(zip(ids, w, strict=True))
    _remember(_rows_seen, (raw[0], raw[1]), row)
    return dict(row)
