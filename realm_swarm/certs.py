"""Test credentials for the secured Zenoh deployment (``realm certs DIR``), made with the ``openssl`` binary.

One directory holds a throw-away CA certificate (``ca.pem``; its key is deleted once every
identity is signed), and per identity ``<name>.pem`` (certificate), ``<name>.key`` (private
key, mode 0600) and ``<name>.password``, plus ``users.txt``, the user/password dictionary every
listening process checks connecting peers against. Access control
(``configs/zenoh/secure.json5``) grants by certificate common name, i.e. by role:

- ``sim`` and ``robot-<i>``: CN ``realm-member`` (may publish the swarm's topics);
- ``operator``: CN ``realm-operator`` (may send goals and watch);
- each ``--guest`` name: CN ``realm-guest``, a valid certificate and password that the access
  control grants nothing (for tests: authenticated, but not a member).

Keep the directory out of version control (``runs/`` is ignored; so is ``*.key``).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

MEMBER_CN = "realm-member"
OPERATOR_CN = "realm-operator"
GUEST_CN = "realm-guest"
DICTIONARY = "users.txt"
CA_CERT = "ca.pem"
_NAME = re.compile(r"^[a-z][a-z0-9-]{0,62}$")


class CertError(RuntimeError):
    """The credentials could not be made; the message says why."""


@dataclass(frozen=True)
class Identity:
    """One process's credentials in a credentials directory."""

    name: str
    """Zenoh user name and file stem (``sim``, ``robot-3``, ``operator``, a guest name)."""
    common_name: str
    """Certificate CN: the role access control grants by."""


def identities(robots: int, guests: tuple[str, ...] = ()) -> list[Identity]:
    """The identities of a swarm of ``robots`` robots: sim, robot-0.., operator, then the guests."""
    if not 1 <= robots <= 256:
        raise CertError(f"robots: must be in [1, 256], got {robots}")
    people = [Identity("sim", MEMBER_CN), *(Identity(f"robot-{i}", MEMBER_CN) for i in range(robots)),
              Identity("operator", OPERATOR_CN), *(Identity(g, GUEST_CN) for g in guests)]
    names = [p.name for p in people]
    for name in names:
        if not _NAME.fullmatch(name):
            raise CertError(f"identity name {name!r}: use a lowercase letter, then lowercase letters, digits or '-'")
    if len(set(names)) != len(names):
        raise CertError(f"identity names must be unique, got {names}")
    return people


def _openssl(args: list[str], cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl binary is not on PATH (needed to make test certificates)")
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {done.stderr.strip()}")


def _leaf_extensions(sans: tuple[str, ...]) -> str:
    # Every process both listens and connects (peer mesh, mutual TLS): server and client use.
    return ("basicConstraints = critical, CA:FALSE\nkeyUsage = critical, digitalSignature\n"
            "extendedKeyUsage = serverAuth, clientAuth\n" + f"subjectAltName = {', '.join(sans)}\n")


def make(out: Path, robots: int, guests: tuple[str, ...] = (), sans: tuple[str, ...] = ("IP:127.0.0.1",),
         days: int = 30) -> list[Identity]:
    """Write a CA, every identity's certificate/key/password and ``users.txt`` into ``out``.

    ``sans``: subjectAltName entries of every certificate (``IP:...``/``DNS:...``): a peer
    checks the address it connects to against them. ``out`` must not hold credentials already.
    """
    people = identities(robots, guests)
    if not sans or not all(s.startswith(("IP:", "DNS:")) for s in sans):
        raise CertError(f"subjectAltName entries must start with IP: or DNS:, got {list(sans)}")
    if not 1 <= days <= 3650:
        raise CertError(f"days: must be in [1, 3650], got {days}")
    out.mkdir(parents=True, exist_ok=True)
    if (out / CA_CERT).exists() or (out / DICTIONARY).exists():
        raise CertError(f"{out} already holds credentials; use an empty directory")
    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    old_umask = os.umask(0o077)  # keys and passwords readable by their owner only
    try:
        _openssl(["req", "-x509", *curve, "-keyout", "ca.key", "-out", CA_CERT, "-days", str(days),
                  "-subj", "/CN=realm-test-ca", "-addext", "basicConstraints=critical,CA:TRUE",
                  "-addext", "keyUsage=critical,keyCertSign,cRLSign"], out)
        (out / "leaf.ext").write_text(_leaf_extensions(sans))
        lines = []
        for p in people:
            _openssl(["req", "-new", *curve, "-keyout", f"{p.name}.key", "-out", f"{p.name}.csr",
                      "-subj", f"/CN={p.common_name}"], out)
            _openssl(["x509", "-req", "-in", f"{p.name}.csr", "-CA", CA_CERT, "-CAkey", "ca.key", "-set_serial",
                      str(secrets.randbits(63)), "-days", str(days), "-extfile", "leaf.ext",
                      "-out", f"{p.name}.pem"], out)
            (out / f"{p.name}.csr").unlink()
            password = secrets.token_urlsafe(24)
            (out / f"{p.name}.password").write_text(password + "\n")
            lines.append(f"{p.name}:{password}")
        (out / DICTIONARY).write_text("\n".join(lines) + "\n")
    finally:
        os.umask(old_umask)
        for leftover in ("ca.key", "leaf.ext"):
            (out / leftover).unlink(missing_ok=True)
    return people
