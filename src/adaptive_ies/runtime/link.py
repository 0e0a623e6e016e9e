"""What a run file says about the plant's link: the endpoint, its security and the nodes' browse paths.

Light on purpose (the standard library only, no numpy, no scenario): a restarted ``adaptive-ies run``
starts its transport process (:mod:`adaptive_ies.runtime.iohost`) before its own heavy imports, and
that process reads the endpoint and the security material here to open the plant's session while the
controller's side still imports numpy and numba. :func:`~adaptive_ies.runtime.config.load_run_config`
reads the same tables with the same functions.
"""

from __future__ import annotations

import ipaddress
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from ..exceptions import ScenarioError

__all__ = ["Security", "Nodes", "SECURE_POLICY", "is_loopback", "endpoint_of", "read_endpoint"]

#: The only secure policy offered and accepted: Basic256Sha256 with SignAndEncrypt.
SECURE_POLICY = "Basic256Sha256_SignAndEncrypt"


def _err(path: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{path}: {msg}")


def is_loopback(url: str) -> bool:
    """True when the host of ``url`` is a loopback address (127.0.0.0/8, ::1 or ``localhost``)."""
    host = urlparse(url).hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _endpoint(where: str, url: Any) -> str:
    """An ``opc.tcp://host:port/`` address, or the error that names ``where``."""
    if not isinstance(url, str) or urlparse(url).scheme != "opc.tcp" or not urlparse(url).hostname:
        raise _err(where, f"expected an opc.tcp://host:port/ address, got {url!r}")
    return url


def _check_keys(table: dict[str, Any], allowed: dict[str, type | tuple[type, ...]], where: str) -> None:
    for key, value in table.items():
        if key not in allowed:
            raise _err(f"{where}.{key}", f"unknown key; allowed keys in [{where}]: {', '.join(allowed)}")
        want = allowed[key]
        if isinstance(value, bool) and bool not in (want if isinstance(want, tuple) else (want,)):
            raise _err(f"{where}.{key}", f"expected {_type_name(want)}, got a boolean")
        if not isinstance(value, want):
            raise _err(f"{where}.{key}", f"expected {_type_name(want)}, got {type(value).__name__}")


def _type_name(want: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false", list: "a list",
             dict: "a table"}
    ws = want if isinstance(want, tuple) else (want,)
    return " or ".join(dict.fromkeys(names.get(w, w.__name__) for w in ws))


@dataclass(frozen=True)
class Security:
    """One end's security material.

    Attributes
    ----------
    policy : str
        ``"Basic256Sha256_SignAndEncrypt"`` or ``"none"`` (the latter only with ``--insecure`` on loopback).
    certificate, private_key : Path or None
        This end's certificate (DER or PEM) and private key (PEM).
    peer_certificates : tuple of Path
        The other end's certificates this end trusts (the server's, for the runtime; the
        runtimes', for the plant server).
    user : str or None
        User name of the user/password identity.
    password_env, password_file : str or None
        Where the password is read from (an environment variable, or a file's first line).
    """

    policy: str = SECURE_POLICY
    certificate: Path | None = None
    private_key: Path | None = None
    peer_certificates: tuple[Path, ...] = ()
    user: str | None = None
    password_env: str | None = None
    password_file: Path | None = None

    @property
    def secure(self) -> bool:
        """True for the encrypted policy."""
        return self.policy != "none"

    def password(self) -> str:
        """The password, from the environment variable or the file named (never from the TOML)."""
        if self.password_env:
            value = os.environ.get(self.password_env)
            if value is None:
                raise ScenarioError(f"security.password_env: the environment variable {self.password_env} is not set")
            return value
        if self.password_file is not None:
            try:
                lines = self.password_file.read_text(encoding="utf-8").splitlines()
            except OSError as exc:
                raise ScenarioError(f"security.password_file: cannot read {self.password_file} ({exc})") from None
            if not lines or not lines[0]:
                raise ScenarioError(f"security.password_file: {self.password_file} is empty")
            return lines[0]
        raise ScenarioError("security: give password_env or password_file with the user")


_SECURITY_KEYS: dict[str, Any] = {"policy": str, "certificate": str, "private_key": str, "peer_certificates": list,
                                  "user": str, "password_env": str, "password_file": str, "password": str}


def _security(table: dict[str, Any], base: Path, where: str, endpoint: str, insecure: bool) -> Security:
    _check_keys(table, _SECURITY_KEYS, where)
    if "password" in table:
        raise _err(f"{where}.password", "a password is never written in the file: give password_env (an "
                   "environment variable) or password_file")
    policy = table.get("policy", SECURE_POLICY)
    if policy not in (SECURE_POLICY, "none"):
        raise _err(f"{where}.policy", f"expected {SECURE_POLICY!r} or 'none', got {policy!r}")
    if insecure:
        policy = "none"
    if policy == "none":
        if not insecure:
            raise _err(f"{where}.policy", "'none' (no security) needs --insecure on the command line")
        if not is_loopback(endpoint):
            raise _err(f"{where}.policy", f"no security is allowed on loopback addresses only, not {endpoint}")
        return Security(policy="none")
    for key in ("certificate", "private_key"):
        if key not in table:
            raise _err(f"{where}.{key}", f"required for {SECURE_POLICY} (make a pair with `adaptive-ies certs`)")
    peers = table.get("peer_certificates", [])
    if not peers or not all(isinstance(p, str) for p in peers):
        raise _err(f"{where}.peer_certificates", "give the other end's certificate files (a list of paths)")
    if "user" not in table:
        raise _err(f"{where}.user", "required: the user name of the user/password identity")
    if "password_env" not in table and "password_file" not in table:
        raise _err(where, "give password_env or password_file (the password is never written in the file)")
    return Security(policy=policy, certificate=base / table["certificate"], private_key=base / table["private_key"],
                    peer_certificates=tuple(base / p for p in peers), user=table["user"],
                    password_env=table.get("password_env"),
                    password_file=base / table["password_file"] if "password_file" in table else None)


@dataclass(frozen=True)
class Nodes:
    """Browse paths (``"0:Objects/2:Plant/2:Q_ghx"``) of the plant's nodes, as the run file names them."""

    states: tuple[str, ...]
    commands: tuple[str, ...]
    applied: tuple[str, ...]
    exogenous: tuple[str, ...]
    tick: str
    tick_ack: str
    plant_time: str


_ENDPOINT_KEYS: dict[str, Any] = {"url": str, "security": dict}
#: The endpoint a run file names when it names none.
DEFAULT_ENDPOINT = "opc.tcp://127.0.0.1:48400/adaptive-ies/"


def endpoint_of(doc: dict[str, Any], base: Path, insecure: bool) -> tuple[str, Security]:
    """The ``[endpoint]`` table of a run file's document: its URL and security (paths relative to ``base``)."""
    ep = doc.get("endpoint", {})
    if not isinstance(ep, dict):
        raise _err("endpoint", f"expected a table, got {type(ep).__name__}")
    _check_keys(ep, _ENDPOINT_KEYS, "endpoint")
    url = _endpoint("endpoint.url", ep.get("url", DEFAULT_ENDPOINT))
    return url, _security(ep.get("security", {}), base, "endpoint.security", url, insecure)


def read_endpoint(path: str | os.PathLike[str], insecure: bool) -> tuple[str, Security]:
    """:func:`endpoint_of` of the run file at ``path`` (raises ``OSError``, ``tomllib.TOMLDecodeError`` or
    :class:`~adaptive_ies.exceptions.ScenarioError`; the full checks are
    :func:`~adaptive_ies.runtime.config.load_run_config`'s)."""
    path = Path(path)
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    return endpoint_of(doc, path.parent, insecure)
