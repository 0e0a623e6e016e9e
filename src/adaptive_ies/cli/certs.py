"""``adaptive-ies certs``: a self-signed certificate pair for each end of a test bed."""

from __future__ import annotations

import argparse
import sys

from . import args as A


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``certs`` sub-command."""
    p = subparsers.add_parser("certs", help="make self-signed OPC UA certificates for a test bed",
                              description="Write plant.der/plant.pem (the plant server's) and runtime.der/runtime.pem "
                              "(the runtime's) and operator.der/operator.pem (an operator's OPC UA client, for the runtime's SetMode) into DIR: RSA-2048 keys, self-signed X.509 certificates with the "
                              "application URIs, localhost and 127.0.0.1. For a test bed only; a plant uses its "
                              "site's certificate authority.")
    p.add_argument("--out", metavar="DIR", default="certs", type=A.output_dir(), help="output folder (default: certs)")
    p.add_argument("--days", type=A.integer(1, 3650), default=365, help="validity in days (default 365)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Make the three pairs."""
    from ..exceptions import ValidationError
    from .plant import require_plant_extra

    require_plant_extra()
    from ..runtime.security import make_test_bed_certificates

    if args.days < 1:
        raise ValidationError(f"--days must be >= 1, got {args.days}")
    pairs = make_test_bed_certificates(args.out, days=args.days)
    for name, (cert, key) in pairs.items():
        print(f"{name}: {cert} {key}", file=sys.stderr)
    return 0
