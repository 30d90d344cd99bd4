"""The lab's certificate authority and host certificates (X.509, ECDSA P-256, the `cryptography` library).

Layout of a lab folder ``DIR``: ``ca.pem`` (CA certificate, public: every host trusts it), ``ca.key`` (CA
private key, 0600: keep it on one machine, ideally offline), and per host ``NAME.pem`` (host certificate)
and ``NAME.key`` (its private key, 0600). Host certificates carry both TLS purposes (serverAuth and
clientAuth): a host accepts connections and opens them.
"""

from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_DAYS = 3650
HOST_DAYS = 365
# clock skew between hosts tolerated at the start of a certificate's validity
BACKDATE = dt.timedelta(minutes=5)
HOST_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")


class PkiError(RuntimeError):
    """A lab folder or certificate problem, worded for one line of error output."""


@dataclass(frozen=True)
class HostIdentity:
    """Paths of one host's TLS material inside a lab folder."""

    ca_pem: Path
    cert_pem: Path
    key_pem: Path

    @classmethod
    def from_spec(cls, spec: str | os.PathLike[str]) -> HostIdentity:
        """``DIR/NAME`` (the AIRDAMPER_NET form) -> DIR/ca.pem, DIR/NAME.pem, DIR/NAME.key (absolute)."""
        base = Path(spec).expanduser().resolve()
        return cls(
            base.parent / "ca.pem", base.with_name(base.name + ".pem"), base.with_name(base.name + ".key")
        )

    @property
    def name(self) -> str:
        return self.cert_pem.stem


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (0600 from the first byte)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _key_bytes(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _key_usage(**allowed: bool) -> x509.KeyUsage:
    """A KeyUsage with only the ``allowed`` bits set."""
    names = ["digital_signature", "content_commitment", "key_encipherment", "data_encipherment"]
    names += ["key_agreement", "key_cert_sign", "crl_sign", "encipher_only", "decipher_only"]
    return x509.KeyUsage(**{name: allowed.get(name, False) for name in names})


def _refuse_existing(*paths: Path) -> None:
    existing = [str(p) for p in paths if p.exists()]
    if existing:
        raise PkiError(
            f"{', '.join(existing)} already exist(s); remove first to replace (see docs/network.md)"
        )


def create_ca(lab_dir: Path, *, common_name: str = "airdamper lab CA", days: int = CA_DAYS) -> Path:
    """Create ``lab_dir/ca.pem`` and ``lab_dir/ca.key``; refuses to overwrite. Returns the CA certificate."""
    lab_dir = Path(lab_dir)
    ca_pem, ca_key = lab_dir / "ca.pem", lab_dir / "ca.key"
    _refuse_existing(ca_pem, ca_key)
    lab_dir.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    start = _now() - BACKDATE
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            _key_usage(key_cert_sign=True, crl_sign=True),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(ca_key, _key_bytes(key))
    ca_pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return ca_pem


def load_ca(lab_dir: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The CA certificate and key of a lab folder (PkiError naming what is missing or wrong)."""
    ca_pem, ca_key = Path(lab_dir) / "ca.pem", Path(lab_dir) / "ca.key"
    for path in (ca_pem, ca_key):
        if not path.is_file():
            raise PkiError(f"{path} not found: create the lab CA first with `airdamper net ca {lab_dir}`")
    cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
    key = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey) or key.public_key() != cert.public_key():
        raise PkiError(f"{ca_key} is not the private key of {ca_pem}")
    return cert, key


def issue_host(
    lab_dir: Path,
    name: str,
    *,
    days: int = HOST_DAYS,
    not_before: dt.datetime | None = None,
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey] | None = None,
) -> HostIdentity:
    """Issue ``lab_dir/NAME.pem`` + ``NAME.key`` (0600), signed by the lab CA (or ``ca``), valid ``days``.

    ``not_before`` (UTC) moves the validity window, e.g. into the past to make an expired certificate.
    """
    if not HOST_NAME.match(name) or name == "ca":
        raise PkiError(f"host name {name!r} must be 1-63 of A-Z a-z 0-9 _ . - (not 'ca')")
    if days < 1:
        raise PkiError(f"--days must be >= 1, got {days}")
    lab_dir = Path(lab_dir)
    ca_cert, ca_key = ca or load_ca(lab_dir)
    identity = HostIdentity.from_spec(lab_dir / name)
    _refuse_existing(identity.cert_pem, identity.key_pem)
    key = ec.generate_private_key(ec.SECP256R1())
    start = (not_before or _now()) - BACKDATE
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            _key_usage(digital_signature=True, key_agreement=True),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(identity.key_pem, _key_bytes(key))
    identity.cert_pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return identity


def check_identity(identity: HostIdentity, *, at: dt.datetime | None = None) -> x509.Certificate:
    """Refuse (PkiError) a host identity that TLS peers would refuse, or that leaks its key.

    Checks: the three files exist; the key is private (no group/other permission bits); the key belongs
    to the certificate; the certificate is signed by ``ca.pem`` and valid now (or at ``at``).
    """
    for path in (identity.ca_pem, identity.cert_pem, identity.key_pem):
        if not path.is_file():
            raise PkiError(
                f"{path} not found (AIRDAMPER_NET=DIR/NAME needs DIR/ca.pem, DIR/NAME.pem, DIR/NAME.key)"
            )
    mode = identity.key_pem.stat().st_mode & 0o777
    if mode & 0o077:
        raise PkiError(f"{identity.key_pem} is readable by others (mode {mode:o}); chmod 600 it")
    try:
        ca = x509.load_pem_x509_certificate(identity.ca_pem.read_bytes())
        cert = x509.load_pem_x509_certificate(identity.cert_pem.read_bytes())
        key = serialization.load_pem_private_key(identity.key_pem.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:  # TypeError: an encrypted key (Fast DDS is given no password)
        raise PkiError(f"cannot read the TLS files of {identity.name}: {exc}") from None
    if key.public_key() != cert.public_key():
        raise PkiError(f"{identity.key_pem} is not the private key of {identity.cert_pem}")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise PkiError(f"{identity.cert_pem} was not issued by the lab CA {identity.ca_pem}") from None
    now = at or _now()
    for label, c in (("CA certificate", ca), ("certificate", cert)):
        path = identity.ca_pem if c is ca else identity.cert_pem
        if now > c.not_valid_after_utc:
            raise PkiError(
                f"{label} {path} expired on {c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
                + (
                    f"; issue a new one: airdamper net issue {path.parent} {identity.name}"
                    if c is cert
                    else ""
                )
            )
        if now < c.not_valid_before_utc:
            raise PkiError(f"{label} {path} is not valid before {c.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")
    return cert
