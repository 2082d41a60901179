"""The fleet's certificate authority: mutual TLS between agents and the collector.

    PKI/ca.pem, ca.key               the fleet CA (EC P-256), key mode 0600
    PKI/collector.pem, .key          the collector's server certificate (SANs: hosts)
    PKI/machines/<customer>/<machine>.pem, .key
                                     a machine certificate; common name
                                     customer/machine#<tag of its serial>
    PKI/office/<customer>.pem, .key  a customer's office certificate (its analysts'
                                     `sql`/`report`/`match` through the collector);
                                     common name office:<customer>#<tag of its serial>
    PKI/revoked.txt                  serial numbers taken out (one per line)

Modes, whatever the umask (a hardened host's 077 included): directories 0755,
certificates and revoked.txt 0644, private keys 0600. The collector's unprivileged
service user reads the public half; only root reads the keys.

Access: `serve --tls-dir` derives Zenoh access control from the issued certificates:
each machine's current certificate (by its common name) may use only
fleet/<customer>/<machine>/**; each customer's office certificate only that customer's
SQL face, fleet/collector/*/sql/<customer> (the collector takes the tenant from the key,
so the certificate decides which rows a query sees, never a flag of the client); the
collector's own certificate (the office's administrators, on the collector's host) all.

Expiry: `pki status` lists every certificate with its expiry (exit 1 when one expires
within --warn-days, for a monitoring job); `serve --tls-dir` logs a warning for each
one expiring within EXPIRY_WARN_DAYS at its start and daily.

Revocation: `pki revoke` records the serial, renames the certificate to *.revoked and
removes the key pair; the collector's access control then no longer lists that common
name, so even a copied key can do nothing. Zenoh reads TLS and access settings when a
session opens: `serve` watches this directory and reopens its session when a machine
is issued or revoked (``--pki-poll``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from shared import wire
from shared.errors import UsageError
from shared.extras import need
from shared.ids import check_id, is_id

__all__ = ["init", "issue_machine", "machine_cn", "common_name", "revoke", "revoked_serials",
           "machine_paths", "machines", "access_control", "status", "expiry_warnings",
           "CertStatus", "OFFICE_CN", "EXPIRY_WARN_DAYS", "office_paths", "office_cn",
           "issue_office", "revoke_office", "offices", "office_customer"]

#: certificates expiring within this many days are warned about
EXPIRY_WARN_DAYS = 30

#: the root of the key space the access control divides
_ROOT = wire.keys.ROOT


def _x():
    need("cryptography", "office", "the fleet's certificates (fleet-collector pki, "
         "serve --tls-dir)")
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    return x509, hashes, serialization, ec, NameOID, ExtendedKeyUsageOID


#: the modes the PKI gives what it writes, whatever the umask
DIR_MODE, PUBLIC_MODE, KEY_MODE = 0o755, 0o644, 0o600


def _mkdir(root: Path, sub: Path) -> None:
    """``root`` (the PKI), ``sub`` below it and every directory between, created if
    missing and each given DIR_MODE (a PKI made under an older umask is mended); missing
    parents of ``root`` too (``pki init --dir /etc/fleet/pki`` under umask 077 would
    otherwise leave /etc/fleet 0700). Parents that exist are left as they are."""
    missing = []
    p = root
    while not p.exists():
        missing.append(p)
        p = p.parent
    chain = list(reversed(missing))[:-1] + [root]    # root itself, created or not
    q = root
    for part in sub.relative_to(root).parts:
        q = q / part
        chain.append(q)
    for p in chain:
        p.mkdir(mode=DIR_MODE, exist_ok=True)
        os.chmod(p, DIR_MODE)


def _write_key(root: Path, path: Path, key) -> None:
    _, _, serialization, _, _, _ = _x()
    data = key.private_bytes(serialization.Encoding.PEM,
                             serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    _mkdir(root, path.parent)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, KEY_MODE)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, KEY_MODE)


def _write_cert(root: Path, path: Path, cert) -> None:
    _, _, serialization, _, _, _ = _x()
    _mkdir(root, path.parent)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, PUBLIC_MODE)
    with os.fdopen(fd, "wb") as fh:
        fh.write(cert.public_bytes(serialization.Encoding.PEM))
    os.chmod(path, PUBLIC_MODE)


def _load(d: Path):
    x509, _, serialization, _, _, _ = _x()
    try:
        ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), None)
    except OSError:
        raise UsageError(f"{d}: no fleet CA here; run `fleet-collector pki init --dir {d}`") \
            from None
    return ca, key


def _sign(subject_cn: str, issuer, issuer_key, days: int, *, ca: bool = False,
          hosts: list[str] | None = None, client: bool = False, serial: int | None = None):
    x509, hashes, _, ec, NameOID, EKU = _x()
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)])
    b = (x509.CertificateBuilder().subject_name(name)
         .issuer_name(issuer.subject if issuer is not None else name)
         .public_key(key.public_key())
         .serial_number(serial if serial is not None else x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5))
         .not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if hosts:
        sans = []
        for h in hosts:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                sans.append(x509.DNSName(h))
        b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    if not ca:
        b = b.add_extension(x509.ExtendedKeyUsage(
            [EKU.CLIENT_AUTH] if client else [EKU.SERVER_AUTH, EKU.CLIENT_AUTH]),
            critical=False)
    cert = b.sign(issuer_key or key, hashes.SHA256())
    return cert, key


def init(d: str | Path, hosts: list[str], days: int = 3650) -> None:
    """A new fleet CA and the collector's certificate for ``hosts``."""
    d = Path(d).resolve()
    if (d / "ca.key").exists():
        raise UsageError(f"{d}: a fleet CA exists already; refusing to overwrite it")
    ca, ca_key = _sign("fleet CA", None, None, days, ca=True)
    _write_key(d, d / "ca.key", ca_key)
    _write_cert(d, d / "ca.pem", ca)
    srv, srv_key = _sign(OFFICE_CN, ca, ca_key, min(days, 825), hosts=hosts)
    _write_key(d, d / "collector.key", srv_key)
    _write_cert(d, d / "collector.pem", srv)


def machine_paths(d: str | Path, customer: str, machine: str) -> tuple[Path, Path]:
    """A machine's certificate and key: PKI/machines/<customer>/<machine>.pem, .key.
    UsageError for an id outside the grammar (shared/ids.py) or a path that would lead
    out of PKI/machines/<customer>/ (a planted symbolic link): the PKI never writes
    anywhere else, so never over ca.* or collector.*."""
    check_id(customer, "customer")
    check_id(machine, "machine id")
    return _pair(Path(d).resolve() / "machines" / customer, machine)


def _pair(base: Path, stem: str) -> tuple[Path, Path]:
    """base/stem.pem and base/stem.key, if both resolve inside ``base``."""
    out = base / f"{stem}.pem", base / f"{stem}.key"
    for f in out:
        if f.resolve().parent != base:
            raise UsageError(f"{f}: leads outside {base} (a symbolic link?); refusing to "
                             "use it")
    return out


def machine_cn(customer: str, machine: str, serial: int) -> str:
    """A machine certificate's common name: customer/machine and a tag of its serial.
    Zenoh's access control matches common names, not serials: the tag is what keeps a
    revoked certificate (or a stolen copy) out once the machine has a new one."""
    return f"{customer}/{machine}#{serial & 0xFFFFFFFF:08x}"


def issue_machine(d: str | Path, customer: str, machine: str, days: int = 825) -> Path:
    """A new certificate and key for the machine (replacing any it had)."""
    x509, *_ = _x()
    machine_paths(d, customer, machine)         # valid ids, paths inside the PKI
    serial = x509.random_serial_number()
    cn = machine_cn(customer, machine, serial)
    if len(cn) > 64:
        raise UsageError(f"{customer}/{machine}: customer and machine id together must be "
                         f"at most {64 - len(cn) + len(customer) + len(machine)} characters "
                         "(a certificate's common name has at most 64)")
    ca, ca_key = _load(Path(d))
    cert, key = _sign(cn, ca, ca_key, days, client=True, serial=serial)
    pem, keyf = machine_paths(d, customer, machine)
    _write_key(Path(d).resolve(), keyf, key)
    _write_cert(Path(d).resolve(), pem, cert)
    return pem


def revoke(d: str | Path, customer: str, machine: str) -> int:
    return _revoke(d, *machine_paths(d, customer, machine), f"{customer}/{machine}")


def _revoke(d: str | Path, pem: Path, keyf: Path, what: str) -> int:
    x509, *_ = _x()
    try:
        cert = x509.load_pem_x509_certificate(pem.read_bytes())
    except OSError:
        raise UsageError(f"no certificate of {what} in {d}") from None
    listed = Path(d) / "revoked.txt"
    fd = os.open(listed, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, PUBLIC_MODE)
    with os.fdopen(fd, "a") as fh:
        fh.write(f"{cert.serial_number:x} {what}\n")
    os.chmod(listed, PUBLIC_MODE)
    pem.rename(pem.with_suffix(".pem.revoked"))
    keyf.unlink(missing_ok=True)
    return cert.serial_number


def office_paths(d: str | Path, customer: str) -> tuple[Path, Path]:
    """A customer's office certificate and key: PKI/office/<customer>.pem, .key (the
    same checks as machine_paths)."""
    check_id(customer, "customer")
    return _pair(Path(d).resolve() / "office", customer)


def office_cn(customer: str, serial: int) -> str:
    """An office certificate's common name; ':' is in no id, so no machine's can match."""
    return f"office:{customer}#{serial & 0xFFFFFFFF:08x}"


def office_customer(pem: str | Path) -> str:
    """The customer an office certificate is for (UsageError if it is not one)."""
    try:
        cn = common_name(Path(pem))
    except OSError as e:
        raise UsageError(f"{pem}: cannot read the certificate: {e.strerror}") from None
    except ValueError:
        raise UsageError(f"{pem}: not a PEM certificate") from None
    if not cn.startswith("office:") or "#" not in cn or not is_id(cn[7:cn.index("#")]):
        raise UsageError(f"{pem}: not a customer's office certificate (common name "
                         f"{cn!r}); issue one with `fleet-collector pki issue --office`")
    return cn[7:cn.index("#")]


def issue_office(d: str | Path, customer: str, days: int = 825) -> Path:
    """A new office certificate and key for ``customer`` (replacing any it had)."""
    x509, *_ = _x()
    pem, keyf = office_paths(d, customer)
    serial = x509.random_serial_number()
    cn = office_cn(customer, serial)
    if len(cn) > 64:
        raise UsageError(f"{customer}: a customer id for an office certificate has at most "
                         f"{64 - len(cn) + len(customer)} characters")
    ca, ca_key = _load(Path(d))
    cert, key = _sign(cn, ca, ca_key, days, client=True, serial=serial)
    _write_key(Path(d).resolve(), keyf, key)
    _write_cert(Path(d).resolve(), pem, cert)
    return pem


def revoke_office(d: str | Path, customer: str) -> int:
    return _revoke(d, *office_paths(d, customer), f"office:{customer}")


def offices(d: str | Path) -> list[str]:
    """The customers with an issued, not revoked office certificate."""
    base = Path(d) / "office"
    if not base.exists():
        return []
    return sorted(p.stem for p in base.glob("*.pem") if is_id(p.stem))


OFFICE_CN = "fleet collector"
_MACHINE_MESSAGES = ["put", "query", "reply", "liveliness_token", "declare_queryable",
                     "declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]


def machines(d: str | Path) -> list[tuple[str, str]]:
    """(customer, machine) of every issued, not revoked machine certificate."""
    base = Path(d) / "machines"
    if not base.exists():
        return []
    return sorted((p.parent.name, p.stem) for p in base.glob("*/*.pem")
                  if is_id(p.parent.name) and is_id(p.stem))


def access_control(d: str | Path) -> dict:
    """Zenoh access control for the collector's router, derived from the PKI: each machine
    certificate may use only its own keys fleet/<customer>/<machine>/**; the office's
    certificate (the collector's) may use all of fleet/**; everything else is denied."""
    ms = machines(d)
    rules = [{"id": f"m{i}", "messages": _MACHINE_MESSAGES, "flows": ["ingress", "egress"],
              "permission": "allow", "key_exprs": [f"{wire.keys.machine(c, m)}/**"]}
             for i, (c, m) in enumerate(ms)]
    # each machine's current certificate by its own common name (with its serial's tag):
    # an older certificate of the same machine, revoked or replaced, matches no subject
    subjects = [{"id": f"s{i}", "cert_common_names": [common_name(machine_paths(d, c, m)[0])]}
                for i, (c, m) in enumerate(ms)]
    policies = [{"rules": [f"m{i}"], "subjects": [f"s{i}"]} for i in range(len(ms))]
    for i, c in enumerate(offices(d)):
        rules.append({"id": f"o{i}", "messages": _MACHINE_MESSAGES,
                      "flows": ["ingress", "egress"], "permission": "allow",
                      "key_exprs": [f"{_ROOT}/collector/*/sql/{c}",
                                    f"{_ROOT}/collector/*/sql/{c}/reader/*"]})
        subjects.append({"id": f"t{i}",
                         "cert_common_names": [common_name(office_paths(d, c)[0])]})
        policies.append({"rules": [f"o{i}"], "subjects": [f"t{i}"]})
    rules.append({"id": "office", "messages": _MACHINE_MESSAGES, "flows": ["ingress", "egress"],
                  "permission": "allow", "key_exprs": [f"{_ROOT}/**"]})
    subjects.append({"id": "office", "cert_common_names": [OFFICE_CN]})
    policies.append({"rules": ["office"], "subjects": ["office"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _read_cert(pem: Path):
    x509, *_ = _x()
    try:
        return x509.load_pem_x509_certificate(pem.read_bytes())
    except (OSError, ValueError) as e:
        raise UsageError(f"{pem}: not a readable certificate ({e})") from None


def _cn(cert) -> str:
    x509, *_ = _x()
    cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
    return str(cn[0].value) if cn else ""


def common_name(pem: Path) -> str:
    return _cn(_read_cert(pem))


def revoked_serials(d: str | Path) -> set[int]:
    f = Path(d) / "revoked.txt"
    if not f.exists():
        return set()
    return {int(line.split()[0], 16) for line in f.read_text().splitlines() if line.strip()}


@dataclass(frozen=True)
class CertStatus:
    """One certificate of the PKI: role (ca, collector, machine), common name, serial
    number, end of validity (UTC) and its file."""

    role: str
    name: str
    serial: int
    not_after: dt.datetime
    path: Path

    def days_left(self, now: dt.datetime) -> float:
        return (self.not_after - now).total_seconds() / 86400.0


def status(d: str | Path) -> list[CertStatus]:
    """Every certificate in use: the CA, the collector's and each machine's not revoked,
    soonest to expire first."""
    d = Path(d)
    if not (d / "ca.pem").exists():
        raise UsageError(f"{d}: no fleet CA here; run `fleet-collector pki init --dir {d}`")
    files = [("ca", d / "ca.pem"), ("collector", d / "collector.pem")]
    files += [("machine", machine_paths(d, c, m)[0]) for c, m in machines(d)]
    files += [("office", office_paths(d, c)[0]) for c in offices(d)]
    out = []
    for role, f in files:
        cert = _read_cert(f)
        out.append(CertStatus(role, _cn(cert), cert.serial_number, cert.not_valid_after_utc, f))
    return sorted(out, key=lambda c: c.not_after)


def expiry_warnings(d: str | Path, now: dt.datetime | None = None,
                    days: float = EXPIRY_WARN_DAYS) -> list[str]:
    """One line for each certificate expired or expiring within ``days``."""
    now = now or dt.datetime.now(dt.UTC)
    out = []
    for c in status(d):
        left = c.days_left(now)
        if left <= days:
            when = c.not_after.strftime("%Y-%m-%d %H:%M UTC")
            state = "EXPIRED on" if left <= 0 else f"expires in {left:.0f} days, on"
            out.append(f"{c.role} certificate {c.name!r} (serial {c.serial:x}) {state} {when}"
                       f"{'; renew it' if left > 0 else '; TLS sessions with it fail'}")
    return out
