"""The secured deployment's pieces without a network: goal policy, config checks, credentials, identities."""

from __future__ import annotations

import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest
import zenoh

from realm_swarm import certs
from realm_swarm.config import ConfigError, ZenohConfig, load_config
from realm_swarm.goal_policy import GoalPolicyConfig, inside
from realm_swarm.secure import SecureConfigError, apply_identity, identity_name
from realm_swarm.transport import zenoh_config

ROOT = Path(__file__).resolve().parents[2]
SECURE_JSON5 = ROOT / "configs" / "zenoh" / "secure.json5"
needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl binary")

SQUARE = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]
ELL = [[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [1.0, 1.0], [1.0, 4.0], [0.0, 4.0]]


@pytest.mark.parametrize(("x", "y", "expected"), [
    (2.0, 2.0, True), (0.0, 0.0, True), (4.0, 2.0, True), (2.0, 4.0, True),  # corners and edges count
    (4.01, 2.0, False), (-0.01, 0.0, False), (2.0, 5.0, False), (float("nan"), 1.0, False),
])
def test_point_in_square_goal_area(x, y, expected):
    assert inside(SQUARE, x, y) is expected


@pytest.mark.parametrize(("x", "y", "expected"), [(0.5, 3.0, True), (3.0, 0.5, True), (3.0, 3.0, False),
                                                  (1.0, 2.0, True), (2.0, 2.0, False)])
def test_point_in_non_convex_goal_area(x, y, expected):
    assert inside(ELL, x, y) is expected


def test_goal_policy_refusals_name_the_setting():
    assert GoalPolicyConfig().refusal(100.0, -3.0, remote=True) is None
    closed = GoalPolicyConfig(accept_remote=False)
    assert "goal_policy.accept_remote = false" in (closed.refusal(1.0, 1.0, remote=True) or "")
    assert closed.refusal(1.0, 1.0, remote=False) is None  # the scenario's own goals still go
    fenced = GoalPolicyConfig(area=SQUARE)
    assert fenced.refusal(1.0, 1.0, remote=True) is None
    assert fenced.refusal(5.0, 1.0, remote=True) == \
        "goal (5.00, 1.00) is outside the allowed goal area (goal_policy.area)"


def test_goal_policy_config_is_strict_and_checks_scenario_goals(tmp_path):
    cfg = load_config(None, ["goal_policy.accept_remote=false", f"goal_policy.area={SQUARE}"])
    assert cfg.goal_policy == GoalPolicyConfig(False, SQUARE)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) goal_policy.sources"):
        load_config(None, ["goal_policy.sources=1"])
    with pytest.raises(ConfigError, match=re.escape("goal_policy.area: expected at least 3")):
        load_config(None, ["goal_policy.area=[[0.0, 0.0], [1.0, 1.0]]"])
    with pytest.raises(ConfigError, match="enclose no area"):
        load_config(None, ["goal_policy.area=[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]"])
    scenario = tmp_path / "s.toml"
    scenario.write_text(f"[goal_policy]\narea = {SQUARE}\n[[agent.goals]]\nrobot = 0\nx = 6.0\ny = 1.0\n")
    with pytest.raises(ConfigError, match=r"agent.goals\[0\]: goal \(6.00, 1.00\) is outside the allowed goal area"):
        load_config(scenario)


def test_secure_dir_needs_a_secured_config_file_and_no_multicast():
    with pytest.raises(ConfigError, match=re.escape("needs zenoh.config_file")):
        ZenohConfig(secure_dir="x", multicast_scouting=False)
    with pytest.raises(ConfigError, match=re.escape("needs zenoh.multicast_scouting = false")):
        ZenohConfig(secure_dir="x", config_file=str(SECURE_JSON5))
    with pytest.raises(ConfigError, match="join_timeout_s"):
        ZenohConfig(join_timeout_s=-1.0)


def test_identity_defaults_to_the_role_and_must_exist():
    assert identity_name("", "robot-3") == "robot-3"
    assert identity_name("guest", "robot-3") == "guest"
    with pytest.raises(SecureConfigError, match=re.escape("set zenoh.identity")):
        identity_name("", None)


def test_launch_refuses_the_star_topology_when_secured(tmp_path):
    import threading

    from realm_swarm import launch

    cfg = load_config(None, [f'zenoh.config_file="{SECURE_JSON5}"', f'zenoh.secure_dir="{tmp_path}"',
                             "zenoh.multicast_scouting=false"])
    with pytest.raises(ConfigError, match='launch_topology = "mesh"'):
        launch.main(cfg, None, [], tmp_path / "run", False, threading.Event())


@needs_openssl
def test_realm_certs_makes_role_certificates_private_keys_and_a_dictionary(tmp_path):
    made = certs.make(tmp_path / "c", 2, ("guest",))
    assert [(p.name, p.common_name) for p in made] == [
        ("sim", "realm-member"), ("robot-0", "realm-member"), ("robot-1", "realm-member"),
        ("operator", "realm-operator"), ("guest", "realm-guest")]
    out = tmp_path / "c"
    assert not (out / "ca.key").exists()  # the CA key is gone once everything is signed
    users = dict(line.split(":", 1) for line in (out / "users.txt").read_text().splitlines())
    assert sorted(users) == sorted(p.name for p in made)
    for p in made:
        assert stat.S_IMODE((out / f"{p.name}.key").stat().st_mode) == 0o600
        assert (out / f"{p.name}.password").read_text().strip() == users[p.name]
        text = subprocess.run(["openssl", "x509", "-in", str(out / f"{p.name}.pem"), "-noout", "-subject", "-ext",
                               "subjectAltName,extendedKeyUsage"], capture_output=True, text=True, check=True).stdout
        assert f"CN = {p.common_name}" in text and "IP Address:127.0.0.1" in text and "TLS Web Client" in text
        verify = subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"), str(out / f"{p.name}.pem")],
                                capture_output=True, text=True)
        assert verify.returncode == 0, verify.stderr
    assert len(set(users.values())) == len(users)
    with pytest.raises(certs.CertError, match="already holds credentials"):
        certs.make(out, 2)
    with pytest.raises(certs.CertError, match="identity name"):
        certs.make(tmp_path / "d", 1, ("Bad Name",))


@needs_openssl
def test_zenoh_config_loads_the_identity_or_names_what_is_missing(tmp_path):
    creds = tmp_path / "c"
    certs.make(creds, 1)
    base = {"config_file": str(SECURE_JSON5), "secure_dir": str(creds), "multicast_scouting": False}
    conf = zenoh_config(ZenohConfig(**base), role="robot-0")
    assert conf.get_json("transport/auth/usrpwd/user") == '"robot-0"'
    assert conf.get_json("transport/link/tls/connect_certificate") == f'"{(creds / "robot-0.pem").resolve()}"'
    assert conf.get_json("access_control/enabled") == "true"
    with pytest.raises(SecureConfigError, match=r"no certificate for identity 'robot-7'"):
        zenoh_config(ZenohConfig(**base), role="robot-7")
    (creds / "operator.key").unlink()
    with pytest.raises(SecureConfigError, match=r"no private key for identity 'operator'"):
        zenoh_config(ZenohConfig(**base, identity="operator"), role="robot-0")
    plain = zenoh.Config()
    with pytest.raises(SecureConfigError, match="enable access_control"):
        apply_identity(plain, str(creds), "robot-0")
