"""Certificates for a test bed: ``adaptive-ies certs`` makes a self-signed pair for each end (and one for
an operator's OPC UA client calling the runtime's ``SetMode``).

Each pair is an RSA-2048 key (PEM, PKCS#8, unencrypted, file mode 0600) and a self-signed X.509
certificate (DER) for OPC UA (OPC 10000-6 6.2.2: the application URI and the host in the subject
alternative names, client and server authentication). The plant server trusts the runtime's
certificate and the runtime the plant's: ``peer_certificates`` in the two files.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from pathlib import Path

__all__ = ["make_pair", "make_test_bed_certificates", "OPERATOR_URI"]


def make_pair(out_dir: str | os.PathLike[str], name: str, application_uri: str, *, days: int = 365) -> tuple[Path, Path]:
    """Write ``<name>.der`` (certificate) and ``<name>.pem`` (private key) into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Folder (created if needed).
    name : str
        File stem and common name.
    application_uri : str
        The application's URI (must match the one the program announces).
    days : int
        Validity [days].

    Returns
    -------
    (Path, Path)
        The certificate and the key.
    """
    from asyncua.crypto.cert_gen import dump_private_key_as_pem, generate_private_key, generate_self_signed_app_certificate
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from ..io import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = generate_private_key()
    host = socket.gethostname()
    names = [x509.UniformResourceIdentifier(application_uri), x509.DNSName("localhost"), x509.DNSName(host),
             x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    cert = generate_self_signed_app_certificate(key, f"adaptive-ies {name}", {"organizationName": "adaptive-ies"},
                                                names, [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH],
                                                days=days)
    cert_path, key_path = out / f"{name}.der", out / f"{name}.pem"
    pem = dump_private_key_as_pem(key)

    def write_key(p: str) -> None:
        Path(p).write_bytes(pem)

    atomic_write(key_path, write_key)
    os.chmod(key_path, 0o600)
    atomic_write(cert_path, lambda p: Path(p).write_bytes(cert.public_bytes(Encoding.DER)))
    return cert_path, key_path


#: Application URI of an operator's OPC UA client (in the operator pair of a test bed).
OPERATOR_URI = "urn:adaptive-ies:operator"


def make_test_bed_certificates(out_dir: str | os.PathLike[str], *, days: int = 365) -> dict[str, tuple[Path, Path]]:
    """The plant server's, the runtime's and an operator station's pairs (the last for ``SetMode``, the
    run file's ``[control]``): ``{"plant": (der, pem), "runtime": (der, pem), "operator": (der, pem)}``."""
    from .adapter import RUNTIME_URI
    from .plant import SERVER_URI

    return {"plant": make_pair(out_dir, "plant", SERVER_URI, days=days),
            "runtime": make_pair(out_dir, "runtime", RUNTIME_URI, days=days),
            "operator": make_pair(out_dir, "operator", OPERATOR_URI, days=days)}
