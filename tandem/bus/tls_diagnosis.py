"""Why a mutual-TLS session was refused, in words: Zenoh says only that it could not connect.

Called once a TLS session failed to open, it looks at what this process holds and at what the router presents:
- this process's certificate or the authority's expired, or not valid yet (a clock far off);
- this process's certificate not issued by the authority beside it (files of two `tandem keys` runs mixed);
- the router's certificate expired, or not issued by this process's authority (the router runs another cell's
  keys): fetched with one TLS handshake of our own, which verifies nothing;
- else the router refused this certificate for a reason of its own (another authority on the router's side).
"""

from __future__ import annotations

import datetime
import socket
import ssl
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tandem.bus.security import TlsFiles

HANDSHAKE_TIMEOUT_S = 2.0


def _validity(cert: Any, what: str, now: datetime.datetime) -> str | None:
    if now > cert.not_valid_after_utc:
        return f"{what} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
    if now < cert.not_valid_before_utc:
        return f"{what} is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this clock right?)"
    return None


def _issued_by(cert: Any, ca: Any) -> bool:
    try:
        cert.verify_directly_issued_by(ca)
    except Exception:  # cryptography's InvalidSignature, or a certificate of another issuer
        return False
    return True


def _router_certificate(endpoint: str, files: TlsFiles) -> bytes | None:
    """The DER certificate the router at `tls/HOST:PORT` presents (our own certificate offered, nothing verified)."""
    host, _, port = endpoint.removeprefix("tls/").rpartition(":")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        context.load_cert_chain(files.cert, files.key)
        with (
            socket.create_connection((host.strip("[]"), int(port)), timeout=HANDSHAKE_TIMEOUT_S) as raw,
            context.wrap_socket(raw, server_hostname=host.strip("[]")) as tls,
        ):
            return tls.getpeercert(binary_form=True)
    except (OSError, ValueError):
        return None


def why_refused(files: TlsFiles, connect: Sequence[str], now: datetime.datetime | None = None) -> str:
    """The likeliest reason a session with `files` was refused by the routers at `connect` (see the docstring)."""
    from cryptography import x509

    now = now or datetime.datetime.now(datetime.UTC)
    try:
        ca = x509.load_pem_x509_certificate(Path(files.ca).read_bytes())
        own = x509.load_pem_x509_certificate(Path(files.cert).read_bytes())
    except (OSError, ValueError) as err:
        return f"the certificate files cannot be read ({err})"
    for cert, what in ((own, f"this process's certificate {files.cert}"), (ca, f"the authority {files.ca}")):
        reason = _validity(cert, what, now)
        if reason is not None:
            return reason
    if not _issued_by(own, ca):
        return f"{files.cert} was not issued by {files.ca} (files of two `tandem keys` runs mixed?)"
    for endpoint in connect:
        if not endpoint.startswith("tls/"):
            continue
        der = _router_certificate(endpoint, files)
        if der is None:
            continue
        theirs = x509.load_der_x509_certificate(der)
        reason = _validity(theirs, f"the router's certificate at {endpoint}", now)
        if reason is not None:
            return reason
        if not _issued_by(theirs, ca):
            return (
                f"the router at {endpoint} presents a certificate of another authority than {files.ca}: it runs "
                "another cell's keys (make both sides' keys with one `tandem keys` run)"
            )
    return "the router refused this certificate (was it issued by the router's own ca.pem?)"
