"""Multi-host for real: the sim and four robots in five network namespaces, Zenoh across a bridged LAN.

Each robot is a Zenoh client of the sim's router at the sim's LAN address (explicit endpoints,
no multicast); nothing leaves the test's namespaces. Every host's link drops 10 % of the packets
it sends, in the kernel: by ``tc netem`` where the kernel has netem, else by a random-drop BPF
filter on the link (``netns.apply_bpf_loss``). The loss is measured across the LAN before the
run. Only where neither can be set up is the same 10 % applied as message loss by the simulated
radio instead (and the test says so), so the run is never a silent no-op.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid

import pytest

from tests.integration.netns import (
    NetnsUnavailable,
    apply_bpf_loss,
    apply_netem,
    bpf_loss_supported,
    check_available,
    exists,
    lan,
    measured_loss,
    netem_supported,
)
from tests.integration.procs import ROOT, running, wait_for

LOSS = 0.10
PORT = 7447
"""Any port: every namespace is new and empty."""


@pytest.mark.parametrize("exchange", ["pipelined", "sync"])
def test_four_robots_in_four_namespaces_keep_los_with_10_percent_loss(tmp_path, capsys, exchange):
    # Lockstep either way. The sync exchange waits for every linked neighbour's message of each of
    # its n + 1 exchanges per tick; a lost one costs its 0.5 s wait: 60 ticks took 100 s (measured).
    if exchange == "sync" and os.environ.get("REALM_LONG_TESTS") != "1":
        pytest.skip("the sync exchange with 10 % loss takes ~100 s here; REALM_LONG_TESTS=1 runs it")
    try:
        check_available()
    except NetnsUnavailable as exc:
        pytest.skip(f"cannot make network namespaces here: {exc}")
    swarm = f"t{uuid.uuid4().hex[:8]}"
    out = tmp_path / "run"
    with lan(5) as hosts:
        names = [h.netns for h in hosts]
        sim_host, robots = hosts[0], hosts[1:]
        no_netem = netem_supported(sim_host)
        no_bpf = bpf_loss_supported(sim_host) if no_netem is not None else None
        if no_netem is None:
            for h in hosts:
                apply_netem(h, LOSS * 100, delay_ms=2.0)
            how = "tc netem"
        elif no_bpf is None:
            for h in hosts:
                apply_bpf_loss(h, LOSS * 100)
            how = f"a tc BPF random-drop filter on every link ({no_netem})"
        else:
            how = f"the sim radio: {no_netem}; {no_bpf}"
        kernel_loss = no_netem is None or no_bpf is None
        loss = ["--set", "radio.loss=0.0"] if kernel_loss else ["--set", f"radio.loss={LOSS}"]
        # Up to three probes: the filter's loss is the least the LAN can lose, and a loaded machine
        # only adds to it (a clean-clone run here measured 19.7 % once with the filter at 10 %, not
        # reproduced with the cores kept busy; the cause is not known). A missing filter reads ~0 %.
        probes: list[float] = []
        while kernel_loss and len(probes) < 3 and not (probes and 0.06 <= min(probes) <= 0.14):
            probes.append(measured_loss(robots[0], sim_host, port=9911 + len(probes)))
        probe = min(probes) if probes else None
        with capsys.disabled():
            print(f"\n[netns] loss {LOSS:.0%} by {how}"
                  + (f"; measured robot 0 -> sim: {', '.join(f'{x:.1%}' for x in probes)} of 2000 UDP datagrams"
                     if probes else ""))
        if probe is not None:
            # 2000 draws at p = 0.1: the standard deviation is 0.67 %, so this holds unless the loss is not there.
            assert 0.06 <= probe <= 0.14, f"kernel loss on the LAN measured {probes}, configured {LOSS:.0%}"
        common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=4", "--set", "zenoh.multicast_scouting=false",
                  "--set", "agent.goals=[{robot = 0, x = 6.0, y = 5.0}]",
                  "--set", f'agent.exchange="{exchange}"', *loss]
        cli = [sys.executable, "-m", "realm_swarm.cli"]
        logs = [(tmp_path / f"{n}.log").open("wb") for n in ("sim", "agent0", "agent1", "agent2", "agent3")]
        sim = subprocess.Popen(sim_host.command([*cli, "sim", "--lockstep", "--duration", "6", "--out", str(out),
                                                 *common, "--listen", f"tcp/{sim_host.address}:{PORT}"]),
                               cwd=ROOT, stdout=logs[0], stderr=subprocess.STDOUT)
        agents = [
            subprocess.Popen(h.command([*cli, "agent", "--id", str(k), *common, "--set", 'zenoh.mode="client"',
                                        "--connect", f"tcp/{sim_host.address}:{PORT}"]),
                             cwd=ROOT, stdout=logs[k + 1], stderr=subprocess.STDOUT)
            for k, h in enumerate(robots)
        ]
        try:
            with running(sim, *agents):
                wait_for(lambda: sim.poll() is not None, 240, "the lockstep run across namespaces to finish")
        finally:
            for f in logs:
                f.close()
    assert not any(exists(n) for n in names), "a namespace was left behind"
    assert sim.returncode == 0, (tmp_path / "sim.log").read_text()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert summary["status"] == "completed" and summary["ticks"] == 60
    assert summary["collisions"] == 0 and summary["invalid_messages"] == 0
    assert all(r["true_connected"] for r in lines), summary["connected_fraction"]
    assert sorted(lines[-1]["lambda2_est"]) == ["0", "1", "2", "3"]  # every robot ran across the LAN
    assert summary["robots_lost"] == []
    # The robots moved (robot 0 towards its goal), so LoS was kept while something happened.
    assert lines[-1]["positions"]["0"] != lines[0]["positions"]["0"]
