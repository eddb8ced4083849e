"""``realm eval SUITE``: scenarios x controller variants x seeds, headless, into one table.

A suite is a TOML file::

    seeds = [1, 2, 3, 4, 5]
    ticks = 3000                      # cap per run (the run also ends when every goal is done)

    [[scenario]]
    name = "office"
    config = "../demo.toml"           # relative to the suite file
    set = ["robots.count=4"]          # optional overrides
    ticks = 24000                     # optional: this scenario's own cap (a big world needs longer)

    [[variant]]
    name = "realm"
    set = []

Each run steps the robot nodes in process against the simulator in lockstep (the same node
code and message encodings as the processes; ``InProcessTeam``) and writes
``OUT/<scenario>/<variant>/seed<k>/summary.json``. A variant ``alone`` is run automatically
per scenario and seed: robot 0 by itself with the same goals, the time the team's time is
compared with. A suite whose robots all have goals of their own names its reference instead,
``baseline = "no-los"`` (one of its variants, e.g. the same task without the LoS constraint),
and no ``alone`` is run. ``rate_reference = "no-connectivity"`` (a variant, or ``alone``) adds
each variant's time to 90 % coverage against that variant's in the same scenario and seed (how
much slower keeping line of sight explores). The table (``table.md``, ``table.csv``) aggregates
per scenario and variant; besides the spread it gives the leader's mean speed (in-process runs
know each robot's role), which tells a convoy whose leader waits from one whose route is longer.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from realm_swarm.config import ConfigError, load_config, read_toml_file
from realm_swarm.progress import Progress, Snapshot

log = logging.getLogger("realm.eval")


class SuiteError(ValueError):
    """A malformed suite file (names the file and the problem)."""


@dataclass(frozen=True)
class Scenario:
    """A scenario file with overrides."""

    name: str
    config: Path
    overrides: tuple[str, ...]
    ticks: int | None = None
    """This scenario's cap per run; None: the suite's ``ticks``."""


@dataclass(frozen=True)
class Variant:
    """A controller variant: overrides applied on top of every scenario."""

    name: str
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class Suite:
    """What ``realm eval`` runs."""

    seeds: tuple[int, ...]
    ticks: int
    scenarios: tuple[Scenario, ...]
    variants: tuple[Variant, ...]
    baseline: str = "alone"
    """The variant every time is compared with: ``alone`` (run automatically) or one of ``variants``."""
    rate_reference: str | None = None
    """The variant every time to 90 % coverage is compared with (None: no such column)."""


def load_suite(path: Path) -> Suite:
    """Parse and check a suite file."""
    data = read_toml_file(path, "suite", SuiteError)
    unknown = set(data) - {"seeds", "ticks", "scenario", "variant", "baseline", "rate_reference"}
    if unknown:
        raise SuiteError(f"{path}: unknown key(s) {sorted(unknown)}")
    seeds = data.get("seeds", [1])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise SuiteError(f"{path}: seeds must be a non-empty list of integers >= 0")
    ticks = data.get("ticks", 3000)
    if not isinstance(ticks, int) or ticks < 1:
        raise SuiteError(f"{path}: ticks must be a positive integer")

    def entries(key: str, fields: set[str]) -> list[dict[str, Any]]:
        items = data.get(key, [])
        if not isinstance(items, list) or not items:
            raise SuiteError(f"{path}: needs at least one [[{key}]] table")
        for k, item in enumerate(items):
            extra = set(item) - fields
            if extra or "name" not in item:
                raise SuiteError(f"{path}: [[{key}]] #{k + 1}: needs 'name'; unknown key(s) {sorted(extra)}")
            if not all(isinstance(s, str) for s in item.get("set", [])):
                raise SuiteError(f"{path}: [[{key}]] {item['name']}: 'set' must be a list of strings")
        return items

    scenario_items = entries("scenario", {"name", "config", "set", "ticks"})
    for item in scenario_items:
        cap = item.get("ticks")
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
            raise SuiteError(f"{path}: scenario {item['name']}: ticks must be a positive integer, got {cap!r}")
    scenarios = tuple(
        Scenario(str(s["name"]), (path.parent / str(s["config"])).resolve(), tuple(s.get("set", [])), s.get("ticks"))
        for s in scenario_items
    )
    for s in scenarios:
        if not s.config.is_file():
            raise SuiteError(f"{path}: scenario {s.name}: config {s.config} not found")
    variants = tuple(Variant(str(v["name"]), tuple(v.get("set", []))) for v in entries("variant", {"name", "set"}))
    names = [v.name for v in variants]
    if "alone" in names or len(set(names)) != len(names):
        raise SuiteError(f"{path}: variant names must be distinct and not 'alone' (reserved)")
    baseline = data.get("baseline", "alone")
    if baseline != "alone" and baseline not in names:
        raise SuiteError(f"{path}: baseline {baseline!r} is not one of the variants {names}")
    reference = data.get("rate_reference")
    if reference is not None and reference not in (*names, "alone"):
        raise SuiteError(f"{path}: rate_reference {reference!r} is not 'alone' or one of the variants {names}")
    if reference == "alone" and baseline != "alone":
        raise SuiteError(f"{path}: rate_reference 'alone' needs the automatic 'alone' (baseline is {baseline!r})")
    return Suite(tuple(seeds), ticks, scenarios, variants, baseline, reference)


def run_one(config: Path, overrides: list[str], seed: int, ticks: int, progress: Progress | None = None
            ) -> dict[str, Any]:
    """One lockstep run in process; the summary fields the table needs (``progress`` shown per tick)."""
    from agents.harness import InProcessTeam
    from sim_server.sim import load_world

    cfg = load_config(config, [*overrides, f"run.seed={seed}", "run.lockstep=true"])
    team = InProcessTeam(cfg, load_world(cfg, config.parent), seed=seed)
    connected = false_edges = losses = 0
    was_connected = True
    min_lambda2 = np.inf
    spread: list[float] = []
    leader_speeds: list[float] = []
    leader_prev: tuple[int, np.ndarray] | None = None
    coverage_at: dict[float, float | None] = {0.9: None, 0.95: None}
    done_at = None
    start = time.perf_counter()
    tick = 0
    for tick in range(1, ticks + 1):
        entry = team.step()
        truth = entry.obs.truth
        connected += bool(truth.connected)
        losses += int(was_connected and not truth.connected)
        was_connected = bool(truth.connected)
        min_lambda2 = min(min_lambda2, float(truth.lambda2))
        pos = entry.obs.positions
        if leader_prev is not None:  # what the leader of the tick before did with its command
            leader_speeds.append(float(np.linalg.norm(pos[leader_prev[0]] - leader_prev[1])) / cfg.run.dt_s)
        lead = next((n.robot_id for n in team.live_nodes() if n.role == "leader"), -1)
        leader_prev = (lead, pos[lead].copy()) if lead >= 0 else None
        if pos.shape[0] > 1:
            d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
            spread.append(float(d[np.triu_indices(pos.shape[0], 1)].mean()))
        for level in coverage_at:
            if coverage_at[level] is None and team.sim.coverage.fraction >= level:
                coverage_at[level] = tick * cfg.run.dt_s
        for tel in entry.telemetry:
            false_edges += sum(1 for j, b in tel.beta.items() if b > 0 and not truth.los[tel.robot_id, j])
        if progress is not None:
            progress.update(Snapshot(
                tick * cfg.run.dt_s, ticks * cfg.run.dt_s, entry.obs.coverage, truth.lambda2, truth.connected,
                sum(n.goals_reached for n in team.nodes), sum(n.goals_total for n in team.nodes),
            ))
        with_goals = [n for n in team.nodes if n.goals_total]
        if cfg.explore.enabled and all(n.explore_state() == "done" for n in team.nodes):
            done_at = tick * cfg.run.dt_s
            break
        if not cfg.explore.enabled and with_goals and all(not n.goals for n in with_goals):
            done_at = tick * cfg.run.dt_s
            break
    return {
        "robots": cfg.robots.count,
        "ticks": tick,
        "connected_fraction": connected / max(tick, 1),
        "collisions": team.sim.counters.collisions,
        "false_edges": false_edges,
        "goals_reached": sum(n.goals_reached for n in team.nodes),
        "goals_total": sum(n.goals_total for n in team.nodes),
        "done_at_s": done_at,
        "guard_cuts": sum(n.guard_refusals for n in team.nodes),
        "los_loss_events": losses,
        "min_true_lambda2": float(min_lambda2),
        "coverage": float(team.sim.coverage.fraction),
        "time_to_coverage_90_s": coverage_at[0.9],
        "time_to_coverage_95_s": coverage_at[0.95],
        "spread_mean_m": float(np.mean(spread)) if spread else 0.0,
        "leader_speed_mean_mps": float(np.mean(leader_speeds)) if leader_speeds else None,
        "leader_slowed_fraction": (float(np.mean(np.array(leader_speeds) < 0.5 * cfg.agent.nav_speed_mps))
                                   if leader_speeds else None),
        "exploration": ("complete" if done_at is not None else "incomplete") if cfg.explore.enabled else None,
        "wall_s": round(time.perf_counter() - start, 2),
    }


def run_suite(path: Path, out: Path, only: str | None = None, seeds: list[int] | None = None,
              show: bool = True, scenarios: str | None = None) -> list[dict[str, Any]]:
    """Run every (scenario, variant, seed) of the suite; write summaries and the table (``show``: progress).

    ``only`` and ``scenarios`` (comma-separated names) keep a part of the suite's variants and scenarios.
    """
    suite = load_suite(path)
    if seeds:
        suite = replace(suite, seeds=tuple(seeds))
    if scenarios is not None:
        picked = set(scenarios.split(","))
        missing = picked - {s.name for s in suite.scenarios}
        if missing:
            raise SuiteError(f"{path}: no scenario(s) {sorted(missing)} in the suite "
                             f"(it has {[s.name for s in suite.scenarios]})")
        suite = replace(suite, scenarios=tuple(s for s in suite.scenarios if s.name in picked))
    rows: list[dict[str, Any]] = []
    auto = (Variant("alone", ("robots.count=1",)),) if suite.baseline == "alone" else ()
    jobs = [(s, v) for s in suite.scenarios for v in (*auto, *suite.variants)]
    wanted = None if only is None else {*only.split(","), suite.baseline}
    unknown = set() if wanted is None else wanted - {v.name for v in suite.variants} - {"alone"}
    if unknown:
        raise SuiteError(f"{path}: no variant(s) {sorted(unknown)} in the suite")
    jobs = [(s, v) for s, v in jobs if wanted is None or v.name in wanted]
    total = len(jobs) * len(suite.seeds)
    done = 0
    started = time.monotonic()
    for scenario, variant in jobs:
        for seed in suite.seeds:
            run_dir = out / scenario.name / variant.name / f"seed{seed}"
            run_dir.mkdir(parents=True, exist_ok=True)
            overrides = [*scenario.overrides, *variant.overrides]
            progress = Progress(f"[{done + 1}/{total}] {scenario.name}/{variant.name}/seed{seed}") if show else None
            try:
                summary = run_one(scenario.config, overrides, seed, scenario.ticks or suite.ticks, progress)
                summary["status"] = "completed"
            except (ConfigError, ValueError, OSError) as exc:
                summary = {"status": "failed", "error": str(exc)}
            if progress is not None:
                progress.close()
            summary.update(scenario=scenario.name, variant=variant.name, seed=seed, overrides=overrides)
            (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            rows.append(summary)
            done += 1
            elapsed = time.monotonic() - started
            log.info(
                "[%d/%d] %s / %s / seed %d: %s  (eta %.0fs)", done, total, scenario.name, variant.name, seed,
                _short(summary), elapsed / done * (total - done),
            )
    table = aggregate(rows, suite.baseline, suite.rate_reference)
    write_table(table, out, suite.baseline, suite.rate_reference)
    return table


def _short(s: dict[str, Any]) -> str:
    if s.get("status") != "completed":
        return f"FAILED {s.get('error')}"
    return (f"goals {s['goals_reached']}/{s['goals_total']} connected {s['connected_fraction']:.1%} "
            f"collisions {s['collisions']} time {s['done_at_s']}")


def aggregate(rows: list[dict[str, Any]], baseline: str = "alone",
              rate_reference: str | None = None) -> list[dict[str, Any]]:
    """One row per (scenario, variant): the runs' outcomes and the time against ``baseline``'s.

    ``time_vs_alone_max`` keeps its name for every baseline (the CSV's column); the markdown
    header names the baseline. ``t90_vs_reference_mean``: the mean over seeds of the time to
    90 % coverage over ``rate_reference``'s in the same scenario and seed (seeds where either
    never reached 90 % are left out; None without a reference).
    """
    alone: dict[tuple[str, int], float] = {}
    ref_t90: dict[tuple[str, int], float] = {}
    for r in rows:
        if r["variant"] == baseline and r.get("done_at_s"):
            alone[(r["scenario"], r["seed"])] = float(r["done_at_s"])
        if r["variant"] == rate_reference and r.get("status") == "completed" and r.get("time_to_coverage_90_s"):
            ref_t90[(r["scenario"], r["seed"])] = float(r["time_to_coverage_90_s"])
    out = []
    keys = list(dict.fromkeys((r["scenario"], r["variant"]) for r in rows))
    for scenario, variant in keys:
        runs = [r for r in rows if r["scenario"] == scenario and r["variant"] == variant]
        ok = [r for r in runs if r.get("status") == "completed"]
        finished = [r for r in ok if r.get("done_at_s") is not None]
        ratios = [r["done_at_s"] / alone[(scenario, r["seed"])] for r in finished if (scenario, r["seed"]) in alone]
        conn = [r["connected_fraction"] for r in ok]
        t90_ratios = [r["time_to_coverage_90_s"] / ref_t90[(scenario, r["seed"])] for r in ok
                      if r.get("time_to_coverage_90_s") and (scenario, r["seed"]) in ref_t90]
        out.append({
            "scenario": scenario,
            "variant": variant,
            "robots": ok[0]["robots"] if ok else None,
            "runs": len(runs),
            "failed": len(runs) - len(ok),
            "all_goals": f"{len(finished)}/{len(runs)}",
            "goals_reached": sum(r["goals_reached"] for r in ok),
            "goals_total": sum(r["goals_total"] for r in ok),
            "connected_mean": float(np.mean(conn)) if conn else None,
            "connected_min": float(np.min(conn)) if conn else None,
            "collisions": sum(r["collisions"] for r in ok),
            "false_edges": sum(r["false_edges"] for r in ok),
            "time_mean_s": float(np.mean([r["done_at_s"] for r in finished])) if finished else None,
            "time_vs_alone_max": float(np.max(ratios)) if ratios else None,
            "guard_cuts_mean": float(np.mean([r["guard_cuts"] for r in ok])) if ok else None,
            "los_loss_events": sum(r.get("los_loss_events", 0) for r in ok),
            "min_true_lambda2": float(np.min([r["min_true_lambda2"] for r in ok])) if ok else None,
            "coverage_mean": float(np.mean([r["coverage"] for r in ok])) if ok else None,
            "coverage_min": float(np.min([r["coverage"] for r in ok])) if ok else None,
            "time_to_90_mean_s": _mean([r.get("time_to_coverage_90_s") for r in ok]),
            "spread_mean_m": float(np.mean([r["spread_mean_m"] for r in ok])) if ok else None,
            "t90_vs_reference_mean": float(np.mean(t90_ratios)) if t90_ratios else None,
            "leader_speed_mean_mps": _mean([r.get("leader_speed_mean_mps") for r in ok]),
        })
    return out


def _mean(values: list[Any]) -> float | None:
    """Mean of the values that are not None (None if there are none)."""
    got = [float(v) for v in values if v is not None]
    return float(np.mean(got)) if got else None


def write_table(table: list[dict[str, Any]], out: Path, baseline: str = "alone",
                rate_reference: str | None = None) -> None:
    """``table.csv`` and ``table.md`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    if not table:
        return
    with (out / "table.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    (out / "table.md").write_text(markdown(table, baseline, rate_reference))


def markdown(table: list[dict[str, Any]], baseline: str = "alone", rate_reference: str | None = None) -> str:
    """The table as markdown (the time column against ``baseline``, t90 against ``rate_reference``)."""
    def fmt(v: Any, pct: bool = False) -> str:
        if v is None:
            return "-"
        if pct:
            return f"{v:.1%}"
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    head = ("| scenario | variant | N | done | goals | connected mean / min | LoS losses | min lambda2 | collisions "
            f"| false edges | time [s] | time / {baseline} (max) | coverage mean / min | t90 [s] | spread [m] "
            "| leader speed [m/s] |")
    columns = 16
    if rate_reference is not None:
        head += f" t90 / {rate_reference} |"
        columns += 1
    lines = [head, "|" + "---|" * columns]
    for r in table:
        lines.append(
            f"| {r['scenario']} | {r['variant']} | {fmt(r['robots'])} | {r['all_goals']} | "
            f"{r['goals_reached']}/{r['goals_total']} | {fmt(r['connected_mean'], True)} / "
            f"{fmt(r['connected_min'], True)} | {r['los_loss_events']} | {fmt(r['min_true_lambda2'])} | "
            f"{r['collisions']} | {r['false_edges']} | {fmt(r['time_mean_s'])} | "
            f"{fmt(r['time_vs_alone_max'])} | {fmt(r['coverage_mean'], True)} / {fmt(r['coverage_min'], True)} | "
            f"{fmt(r['time_to_90_mean_s'])} | {fmt(r['spread_mean_m'])} | {fmt(r.get('leader_speed_mean_mps'))} |"
            + (f" {fmt(r.get('t90_vs_reference_mean'))} |" if rate_reference is not None else "")
        )
    return "\n".join(lines) + "\n"
