"""The certificates of a hardware cell: one certificate authority, one certificate per process (mutual TLS).

`tandem keys DIR` writes `ca.pem` (the cell's authority; its key `ca.key` signs the others and should then be
moved off the cell's machines), and for each identity `<identity>.pem` and `<identity>.key`, whose subject
common name is the identity: the router recognises a process by it (`tandem.bus.security`). Every certificate
names 127.0.0.1 and localhost, plus the hosts given, as the addresses it may be reached at. Keys are ECDSA
P-256 (`cryptography`, the kept library for this), written 0600 in a 0700 directory; existing files are never
overwritten unless asked.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tandem.bus.security import IDENTITIES, SecurityError, TlsFiles


@dataclass(frozen=True)
class MadeKeys:
    """What `make_cell_keys` wrote."""

    directory: Path
    identities: tuple[str, ...]
    hosts: tuple[str, ...]
    not_after: datetime.datetime


def tls_files(directory: Path, identity: str) -> TlsFiles:
    """`identity`'s certificate files in a `tandem keys` directory, checked to exist and to be private.

    Raises:
        SecurityError: a file is missing, or a key is readable by group or others.
    """
    files = TlsFiles(ca=directory / "ca.pem", cert=directory / f"{identity}.pem", key=directory / f"{identity}.key")
    for path in (files.ca, files.cert, files.key):
        if not path.is_file():
            msg = f"{path}: no such certificate file (make the cell's keys with `tandem keys {directory}`)"
            raise SecurityError(msg)
    if files.key.stat().st_mode & 0o077:
        msg = f"{files.key}: a private key must be readable by its owner only (chmod 600)"
        raise SecurityError(msg)
    return files


def _san(hosts: Sequence[str]) -> list[object]:
    from cryptography import x509

    names: list[object] = []
    for host in ("127.0.0.1", "localhost", *hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


MAX_DAYS = 2_000_000
"""The longest validity `make_cell_keys` gives [days]: about 5 475 years from now, well within the year 9999."""


def make_cell_keys(
    directory: Path,
    identities: Sequence[str] = IDENTITIES,
    hosts: Sequence[str] = (),
    days: int = 365,
    force: bool = False,
) -> MadeKeys:
    """Write a certificate authority and a certificate per identity into `directory`.

    Raises:
        SecurityError: a file exists (without `force`), a name is not an identity chunk, or `days` < 1.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    if days < 1:
        msg = f"--days must be at least 1, got {days}"
        raise SecurityError(msg)
    if days > MAX_DAYS:
        # A certificate's notAfter is a date up to the year 9999; beyond it the date itself cannot be made.
        msg = f"--days must be at most {MAX_DAYS} (a certificate expires by the year 9999), got {days}"
        raise SecurityError(msg)
    for identity in identities:
        if not identity.replace("_", "").replace("-", "").isalnum():
            msg = f"identity {identity!r} must be letters, digits, '_' or '-'"
            raise SecurityError(msg)
    names = ["ca", *identities]
    if not force:
        taken = [p for n in names for p in (directory / f"{n}.pem", directory / f"{n}.key") if p.exists()]
        if taken:
            msg = f"{taken[0]} exists: keys are not overwritten (--force replaces them all)"
            raise SecurityError(msg)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    # mkdir leaves an existing directory's mode as it was: the private keys' directory is private whatever it was.
    directory.chmod(0o700)
    now = datetime.datetime.now(datetime.UTC)
    not_after = now + datetime.timedelta(days=days)

    def name(common: str) -> x509.Name:
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "tandem cell"),
                x509.NameAttribute(NameOID.COMMON_NAME, common),
            ]
        )

    def write(path: Path, data: bytes, private: bool) -> None:
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)

    def key_bytes(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(name("tandem cell authority"))
        .issuer_name(name("tandem cell authority"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    write(directory / "ca.key", key_bytes(ca_key), private=True)
    write(directory / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    usage = x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH, x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH])
    for identity in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(identity))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(not_after)
            .add_extension(x509.SubjectAlternativeName(_san(hosts)), critical=False)  # type: ignore[arg-type]
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(usage, critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        write(directory / f"{identity}.key", key_bytes(key), private=True)
        write(directory / f"{identity}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    return MadeKeys(directory, tuple(identities), tuple(hosts), not_after)


@dataclass(frozen=True)
class CertificateValidity:
    """When one certificate of a `tandem keys` directory may be used.

    Attributes:
        path: the PEM file.
        subject: its subject's common name (`tandem cell CA` for the authority, else the identity).
        not_before, not_after: its validity (UTC).
    """

    path: Path
    subject: str
    not_before: datetime.datetime
    not_after: datetime.datetime


def certificate_validity(directory: Path) -> list[CertificateValidity]:
    """The validity of every certificate (`*.pem`) in `directory`, the authority's first.

    Raises:
        SecurityError: no `ca.pem`, or a file that is not a PEM certificate.
    """
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    ca = directory / "ca.pem"
    if not ca.is_file():
        msg = f"{ca}: no such certificate file (make the cell's keys with `tandem keys {directory}`)"
        raise SecurityError(msg)
    out = []
    for path in [ca, *sorted(p for p in directory.glob("*.pem") if p.name != "ca.pem")]:
        try:
            cert = x509.load_pem_x509_certificate(path.read_bytes())
        except (OSError, ValueError) as err:
            msg = f"{path}: not a PEM certificate ({err})"
            raise SecurityError(msg) from err
        names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        subject = str(names[0].value) if names else ""
        out.append(CertificateValidity(path, subject, cert.not_valid_before_utc, cert.not_valid_after_utc))
    return out
