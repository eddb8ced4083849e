import numpy as np

from realm_swarm.robot_messages import State, Telemetry
from realm_swarm.status import SwarmTable
from realm_swarm.visibility import VisibleRegion

REGION = VisibleRegion.from_scan(np.full(64, 4.0), np.linspace(-np.pi, np.pi, 64, endpoint=False), 10.0, 150.0)


def test_table_shows_alive_gone_and_missing_robots():
    table = SwarmTable(expected=3)
    table.on_alive(0, False, 1.0)
    table.on_alive(1, False, 1.0)
    st = State(0, 5, 0.5, 1.0, 2.0, 0.0, REGION.to_bytes(), 1.0, "leader", 3.25, 0.8, True)
    table.on_state(st, 2.0)
    table.on_telemetry(Telemetry(0, 5, 0.5, 0.8, 0.1, True, {1: 0.5, 2: 0.0}, {1: 1.0}, 0.0, 0.5, 2.0, "leader",
                                 7, 0, goals_reached=1, goals_total=3), 2.5)
    table.on_alive(1, True, 3.0)
    rows = {r["robot"]: r for r in table.table(now=4.0)}
    assert rows["0"] == {"robot": "0", "alive": "yes", "neighbours": "1", "lambda2_est": "0.800", "role": "leader",
                         "goal": "1/3 3.2m", "last_msg_s": "1.5", "invalid": "7"}
    assert rows["1"]["alive"] == "gone" and rows["2"]["alive"] == "missing"
    assert table.events == ["robot 0: yes", "robot 1: yes", "robot 1: gone"]
    text = table.render(4.0, "demo")
    assert text.splitlines()[0].startswith("swarm demo: 1 alive of 3")
    assert text.splitlines()[1].split() == ["robot", "alive", "neighbours", "lambda2_est", "role", "goal",
                                            "last_msg_s", "invalid"]
    assert not table.complete() or rows["0"]["alive"] == "yes"


def test_a_second_token_keeps_a_robot_alive_until_both_go():
    table = SwarmTable()
    table.on_alive(4, False, 0.0)
    table.on_alive(4, False, 0.0)
    table.on_alive(4, True, 1.0)
    assert table.rows[4].alive == "yes"
    table.on_alive(4, True, 2.0)
    assert table.rows[4].alive == "gone" and table.rows[4].gone_at == 2.0
