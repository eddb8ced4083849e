"""One process's identity in the secured Zenoh deployment, applied to its ``zenoh.Config``.

``zenoh.secure_dir`` names a credentials directory made by ``realm certs`` (see
``realm_swarm.certs``); ``zenoh.config_file`` holds what every process shares (mutual TLS,
user/password, access control: ``configs/zenoh/secure.json5``). Each process authenticates as
its own identity: ``zenoh.identity`` if set, else its role's (``sim``, ``robot-<id>``, ``operator``).
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from realm_swarm.certs import CA_CERT, DICTIONARY
from realm_swarm.config import ConfigError


class SecureConfigError(ConfigError):
    """The secured deployment cannot be set up as configured; the message says what is missing."""


def identity_name(configured: str, role: str | None) -> str:
    """The identity to use: ``configured`` (``zenoh.identity``) if set, else the caller's ``role``."""
    name = configured or role
    if not name:
        raise SecureConfigError("zenoh.secure_dir is set but this process has no identity: set zenoh.identity")
    return name


def apply_identity(conf: zenoh.Config, secure_dir: str, name: str) -> None:
    """Point ``conf``'s TLS and user/password settings at identity ``name`` in ``secure_dir``.

    Raises SecureConfigError when a credential file is missing or the loaded Zenoh config does
    not enable access control (a TLS identity without the shared secure config is not secured).
    """
    base = Path(secure_dir)
    files = {"CA certificate": base / CA_CERT, "user/password dictionary": base / DICTIONARY,
             "certificate": base / f"{name}.pem", "private key": base / f"{name}.key",
             "password": base / f"{name}.password"}
    for what, path in files.items():
        if not path.is_file():
            raise SecureConfigError(f"zenoh.secure_dir: no {what} for identity {name!r} ({path} is missing; "
                                    f"make the directory with `realm certs {base}`)")
    if not _access_control_enabled(conf):
        raise SecureConfigError("zenoh.secure_dir needs zenoh.config_file to enable access_control "
                                "(e.g. configs/zenoh/secure.json5)")
    password = files["password"].read_text(encoding="utf-8").strip()
    if not password:
        raise SecureConfigError(f"zenoh.secure_dir: {files['password']} is empty")
    settings = {
        "transport/link/tls/root_ca_certificate": files["CA certificate"],
        "transport/link/tls/listen_certificate": files["certificate"],
        "transport/link/tls/listen_private_key": files["private key"],
        "transport/link/tls/connect_certificate": files["certificate"],
        "transport/link/tls/connect_private_key": files["private key"],
        "transport/auth/usrpwd/dictionary_file": files["user/password dictionary"],
    }
    for key, path in settings.items():
        conf.insert_json5(key, json.dumps(str(path.resolve())))
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(name))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))


def _access_control_enabled(conf: zenoh.Config) -> bool:
    try:
        return bool(json.loads(conf.get_json("access_control/enabled")))
    except (ValueError, TypeError):
        return False
