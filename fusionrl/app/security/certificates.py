"""Development certificates for the secured router's TLS (``fusion certs DIR``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from fusionrl.app.security.errors import SecurityError

__all__ = ["make_dev_certificates"]


def make_dev_certificates(
    out_dir: str | Path,
    *,
    hosts: Sequence[str] = (),
    days: int = 365,
    force: bool = False,
) -> dict[str, Path]:
    """A development CA and, signed by it, a router (server) and a client certificate.

    Files: ``ca.pem`` ``ca-key.pem`` ``router.pem`` ``router-key.pem`` ``client.pem``
    ``client-key.pem``; keys are mode 0600. The router certificate names ``router`` (its
    compose service), ``localhost``, 127.0.0.1, ::1 and every entry of ``hosts`` (a DNS name
    or an IP address): zenoh verifies the name a client connects to. ECDSA P-256 keys.
    For production, use certificates from your own CA; this one is for trying things out.
    """
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if days < 1:
        raise SecurityError(f"days={days}: a certificate must be valid at least one day")
    out = Path(out_dir)
    names = ("ca", "router", "client")
    paths = {n: out / f"{n}.pem" for n in names} | {f"{n}-key": out / f"{n}-key.pem" for n in names}
    existing = [str(p) for p in paths.values() if p.exists()]
    if existing and not force:
        raise SecurityError(f"{existing[0]} exists; pass --force to replace the certificates")
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fusionrl development"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    def save(stem: str, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> None:
        paths[stem].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path = paths[f"{stem}-key"]
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(
                key.private_bytes(
                    serialization.Encoding.PEM,
                    serialization.PrivateFormat.PKCS8,
                    serialization.NoEncryption(),
                )
            )
        os.chmod(key_path, 0o600)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("fusionrl development CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    save("ca", ca, ca_key)

    def leaf(cn: str, usage: x509.ObjectIdentifier, sans: list[x509.GeneralName]) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
        )
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        save(cn, builder.sign(ca_key, hashes.SHA256()), key)

    sans: list[x509.GeneralName] = []
    for host in ("router", "localhost", "127.0.0.1", "::1", *hosts):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    leaf("router", ExtendedKeyUsageOID.SERVER_AUTH, sans)
    leaf("client", ExtendedKeyUsageOID.CLIENT_AUTH, [x509.DNSName("fusion-client")])
    return paths
