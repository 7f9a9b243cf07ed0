"""Who may move the arm: the cell's credentials, zenoh's access control, and the allow-list.

**The allow-list** (``SENDERS``): which roles' messages on each topic are acted on. It is
enforced twice: by every zenoh instance of a cell with credentials (``access_control``: a put
or a recall reply from a peer whose certificate's common name is not allowed is dropped on
arrival, before any subscriber sees it), and by the machines themselves, on any bus
(``armsm.bus.link``: a semaphore or command from a sender whose announced role may not send
it is refused; detections are taken only from cameras). Liveliness tokens
``armsm/<cell>/alive/<role>/...`` are accepted only from a certificate of that role, so with
credentials the announced role is the certificate's.

**Credentials** (``make_keys``, ``armsm bus keys``): a cell CA (ECDSA P-256, self-signed) and,
per role, a certificate whose common name is the role, signed by the CA, with its private key.
In ``DIR``: ``ca.pem`` (every machine), ``ca.key`` (the CA's key: stays where the keys were
made, it is needed only to make more), ``<role>.pem`` and ``<role>.key`` (only on the machine
that runs that role). ``zenoh://CELL?tls=DIR`` then makes every endpoint ``tls/`` with mutual
authentication against the cell CA (``check_credentials``, ``tls_config``).

``cryptography`` (``pip install 'armsm[secure]'``) is imported only to make keys and to check
credentials more deeply (chain, common name, key pair, dates); without it a cell with
credentials still runs and the files are checked for being readable PEM.
"""

from __future__ import annotations

import datetime
import logging
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from armsm.bus import TOPICS, BusError, Message

log = logging.getLogger("armsm.bus")

#: the roles of a cell: the processes that run in it
ROLES = ("arm", "camera", "carrier", "operator")

#: topic -> the roles whose messages on it are acted on (zenoh puts, recall replies)
SENDERS: dict[str, tuple[str, ...]] = {
    "semaphore": ("operator", "carrier"),
    "commands": ("operator", "carrier"),
    "detections": ("camera",),
    "state": ("arm",),
    "events": ("arm",),
}

#: the common name of ``armsm bus router``'s certificate: trusted to forward what the cell's
#: members send (it enforces the same table on what it receives from them)
ROUTER = "router"

#: the certificates ``make_keys`` makes by default: every role's and the router's
KEY_ROLES = (*ROLES, ROUTER)

CA_CERT, CA_KEY = "ca.pem", "ca.key"
#: every kind of zenoh message the access control knows (zenoh 1.x)
_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
             "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
#: what any peer with the cell's credentials may send us: declarations and questions
_MEMBER_MESSAGES = ("declare_subscriber", "declare_queryable", "query", "liveliness_query",
                    "declare_liveliness_subscriber")


def may_send(role: str | None, topic: str) -> bool:
    """Whether a message on ``topic`` from a sender of ``role`` is acted on."""
    return role is not None and role in SENDERS.get(topic, ())


def topics_of(role: str) -> list[str]:
    """The topics ``role`` may send on."""
    return [t for t in TOPICS if may_send(role, t)]


class AllowList:
    """The receiving side of ``SENDERS`` for one consumer (a ``MachineLink``, a
    ``DetectionFeed``): ``allows(msg, role)`` says whether to act on ``msg`` from a sender of
    ``role`` (None: not announced); a refusal is logged once per sender and role — a warning
    and, when there is a ``machine``, a ``refused`` decision on its log (so on the bus's
    events) — and counted in ``refused``."""

    LOG_AT_MOST = 1000  #: distinct senders logged; beyond, refusals are only counted

    def __init__(self, machine: object | None = None) -> None:
        self.machine = machine
        self.refused = 0
        self._told: set[tuple[str, str | None]] = set()

    def allows(self, msg: Message, role: str | None) -> bool:
        if may_send(role, msg.topic):
            return True
        self.refused += 1
        if (msg.sender, role) in self._told or len(self._told) >= self.LOG_AT_MOST:
            return False
        self._told.add((msg.sender, role))
        who = f"role {role}" if role else "no announced role"
        reason = (f"refused {msg.topic} from {msg.sender} ({who}): only "
                  f"{', '.join(SENDERS.get(msg.topic, ())) or 'nobody'} may send it")
        log.warning("bus: %s (further ones from it are not logged)", reason)
        decide = getattr(self.machine, "decide", None)
        if decide is not None:
            decide("refused", reason, topic=msg.topic, sender=msg.sender, role=role)
        return False


# -- access control (zenoh) ------------------------------------------------------------------------
def access_control(cell: str, roles: Iterable[str] = ROLES) -> dict:
    """zenoh's ``access_control`` section for a cell with credentials (every instance of the
    cell enforces it on what it receives): default deny; a peer whose certificate's common
    name is a role may put (and answer recalls) on that role's topics of ``SENDERS`` and
    declare liveliness tokens under ``alive/<role>/``; any peer of the cell (its certificate
    verified against the cell CA by TLS) may subscribe, query and declare queryables; the
    cell's router (common name ``ROUTER``) may pass on anything of the cell, as it applies this
    table itself to what it receives; we send anything of the cell to any of them."""
    base = f"armsm/{cell}/"  # as armsm.bus.key
    rules = [
        {"id": "member", "permission": "allow", "flows": ["ingress"],
         "messages": list(_MEMBER_MESSAGES), "key_exprs": [f"{base}**"]},
        {"id": "egress", "permission": "allow", "flows": ["egress"],
         "messages": list(_MESSAGES), "key_exprs": [f"{base}**"]},
    ]
    subjects: list[dict] = [{"id": "member"}]  # any peer: only the cell's get through TLS
    policies = [{"rules": ["member", "egress"], "subjects": ["member"]}]
    # the router forwards members' puts, recall answers and tokens: each checked by the router
    # on arrival from its sender (the router's own access control is this same table)
    rules.append({"id": "forward", "permission": "allow", "flows": ["ingress"],
                  "messages": ["put", "reply", "liveliness_token"], "key_exprs": [f"{base}**"]})
    subjects.append({"id": "router", "cert_common_names": [ROUTER]})
    policies.append({"rules": ["forward"], "subjects": ["router"]})
    for role in roles:
        keys = [f"{base}{t}" for t in topics_of(role)]
        keys += [f"{base}retained/*/{t}" for t in topics_of(role)]
        names = []
        if keys:
            rules.append({"id": f"send-{role}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "reply"], "key_exprs": keys})
            names.append(f"send-{role}")
        rules.append({"id": f"alive-{role}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"],
                      "key_exprs": [f"{base}alive/{role}/**"]})
        names.append(f"alive-{role}")
        subjects.append({"id": f"role-{role}", "cert_common_names": [role]})
        policies.append({"rules": names, "subjects": [f"role-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# -- using credentials ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Credentials:
    """The files of one process's credentials: the cell CA, its role's certificate and key."""

    ca: Path
    cert: Path
    key: Path
    role: str


def check_credentials(folder: str | os.PathLike, role: str, cell: str | None = None
                      ) -> Credentials:
    """The credentials of ``role`` in ``folder`` (``ca.pem``, ``<role>.pem``, ``<role>.key``),
    checked: readable PEM files; with ``cryptography``, also a certificate of common name
    ``role`` signed by that CA, in its validity period, matching the key (and of ``cell``,
    when the CA names one). ``BusError`` (one line, naming the file) otherwise."""
    d = Path(folder).expanduser().resolve()  # zenoh reads the files: absolute paths
    if not str(folder):
        raise BusError("tls= needs the folder of the cell's credentials (armsm bus keys)")
    if not d.is_dir():
        raise BusError(f"tls: no credentials folder {d} (make one with armsm bus keys)")
    creds = Credentials(d / CA_CERT, d / f"{role}.pem", d / f"{role}.key", role)
    texts = {}
    for path, what in ((creds.ca, "certificate"), (creds.cert, "certificate"),
                       (creds.key, "private key")):
        try:
            texts[path] = path.read_bytes()
        except FileNotFoundError:
            hint = (f" (no credentials for role {role!r}: armsm bus keys --roles ...)"
                    if path != creds.ca else "")
            raise BusError(f"tls: {path} is missing{hint}") from None
        except OSError as exc:
            raise BusError(f"tls: cannot read {path}: {exc.strerror or exc}") from None
        marker = b"-----BEGIN CERTIFICATE-----" if what == "certificate" else b"PRIVATE KEY-----"
        if marker not in texts[path]:
            raise BusError(f"tls: {path} is not a PEM {what}")
    mode = creds.key.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("bus: %s can be read by other users (mode %o): chmod 600 it", creds.key,
                    stat.S_IMODE(mode))
    try:
        import cryptography  # noqa: F401
    except ImportError:
        return creds
    _check_deeply(creds, texts, cell)
    return creds


def _check_deeply(creds: Credentials, texts: dict[Path, bytes], cell: str | None) -> None:
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.serialization import (
        Encoding,
        PublicFormat,
        load_pem_private_key,
    )
    from cryptography.x509.oid import NameOID

    def load_cert(path: Path) -> x509.Certificate:
        try:
            return x509.load_pem_x509_certificate(texts[path])
        except ValueError:
            raise BusError(f"tls: {path} is not a PEM certificate (it does not parse)"
                           ) from None

    ca, cert = load_cert(creds.ca), load_cert(creds.cert)
    try:
        private = load_pem_private_key(texts[creds.key], password=None)
    except (ValueError, TypeError):
        raise BusError(f"tls: {creds.key} is not a PEM private key without a passphrase (it "
                       "does not load)") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    for path, c in ((creds.ca, ca), (creds.cert, cert)):
        if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
            raise BusError(f"tls: {path} is valid from {c.not_valid_before_utc:%Y-%m-%d} to "
                           f"{c.not_valid_after_utc:%Y-%m-%d}, not now")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise BusError(f"tls: {creds.cert} is not signed by the cell CA {creds.ca} "
                       "(credentials of another cell?)") from None
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [creds.role]:
        raise BusError(f"tls: {creds.cert} is a certificate of {', '.join(map(str, names))!r}"
                       f", not of role {creds.role!r}")
    spki = (Encoding.DER, PublicFormat.SubjectPublicKeyInfo)
    if private.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise BusError(f"tls: {creds.key} is not the key of {creds.cert}")
    ca_cells = [a.value for a in ca.subject.get_attributes_for_oid(
        NameOID.ORGANIZATIONAL_UNIT_NAME)]
    if cell is not None and ca_cells and cell not in ca_cells:
        raise BusError(f"tls: {creds.ca} is the CA of cell {ca_cells[0]!r}, not of {cell!r}")


def tls_endpoints(endpoints: Iterable[str]) -> list[str]:
    """The endpoints of a cell with credentials: ``tcp/`` ones become ``tls/`` (same address),
    ``tls/`` ones stay; any other protocol is a ``BusError`` (it would bypass the TLS)."""
    out = []
    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        if proto not in ("tcp", "tls"):
            raise BusError(f"endpoint {ep!r}: a cell with credentials (tls=) uses tcp/ or tls/ "
                           "endpoints only")
        out.append(f"tls/{rest}")
    return out


def tls_config(creds: Credentials) -> dict:
    """zenoh's ``transport/link/tls`` section: mutual TLS, both sides' certificates verified
    against the cell CA. The peer's host name is not checked (``verify_name_on_connect``
    off): a peer is anyone holding a certificate of the cell, whatever its address, and its
    role is its certificate's common name (``access_control``)."""
    return {"root_ca_certificate": str(creds.ca), "enable_mtls": True,
            "listen_certificate": str(creds.cert), "listen_private_key": str(creds.key),
            "connect_certificate": str(creds.cert), "connect_private_key": str(creds.key),
            "verify_name_on_connect": False}


# -- making credentials ---------------------------------------------------------------------------
def make_keys(cell: str, folder: str | os.PathLike, roles: Iterable[str] = KEY_ROLES, *,
              force: bool = False, days: int = 3650) -> list[Path]:
    """Make a cell's credentials in ``folder`` (see the module docstring): a new CA and a
    certificate and key per role, valid ``days`` days. Refuses (``BusError``) to replace any
    existing file unless ``force``. Every file is written atomically; private keys are mode
    0600 from the start, the folder is made 0700. Returns the files written."""
    from armsm.bus import check_cell, check_name

    roles = list(dict.fromkeys(r.strip() for r in roles if r.strip()))
    check_cell(cell)
    bad = [r for r in roles if not check_name(r) or r == "ca"]
    if not roles or bad:
        raise BusError(f"bad role name(s) {', '.join(map(repr, bad)) or '(none given)'}: "
                       "use letters, digits, '-' and '_'")
    if days < 1:
        raise BusError(f"--days must be at least 1, not {days}")
    d = Path(folder).expanduser()
    files = [d / CA_CERT, d / CA_KEY] + [d / f"{r}.{ext}" for r in roles for ext in ("pem",
                                                                                      "key")]
    there = [p for p in files if p.exists()]
    if there and not force:
        raise BusError(f"{there[0]} exists: not replacing credentials "
                       f"({len(there)} file(s) there; --force makes new ones)")
    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise BusError("making credentials needs cryptography: pip install 'armsm[secure]'"
                       ) from None
    texts = _generate(cell, roles, days)
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise BusError(f"cannot make {d}: {exc.strerror or exc}") from None
    for name, text in texts.items():
        _write(d / name, text, private=name.endswith(".key"))
    return [d / name for name in texts]


def _write(path: Path, text: str, private: bool) -> None:
    """Write ``text`` atomically; a private key is 0600 before any byte of it is written (the
    atomic writer keeps the mode of the file it replaces)."""
    from hal.atomic import write_text_atomic

    if private:
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except FileExistsError:
            os.chmod(path, 0o600)
    write_text_atomic(path, text)


def _generate(cell: str, roles: list[str], days: int) -> dict[str, str]:
    """{file name: PEM text} of a new CA and of a certificate and key per role."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    def name(common: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "armsm"),
                          x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, cell),
                          x509.NameAttribute(NameOID.COMMON_NAME, common)])

    def usage(sign_certs: bool) -> x509.KeyUsage:
        return x509.KeyUsage(digital_signature=not sign_certs, content_commitment=False,
                             key_encipherment=False, data_encipherment=False,
                             key_agreement=False, key_cert_sign=sign_certs, crl_sign=sign_certs,
                             encipher_only=False, decipher_only=False)

    def pem_key(k: ec.EllipticCurvePrivateKey) -> str:
        return k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                               serialization.NoEncryption()).decode()

    def pem_cert(c: x509.Certificate) -> str:
        return c.public_bytes(serialization.Encoding.PEM).decode()

    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(f"armsm cell {cell} CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(usage(True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    out = {CA_CERT: pem_cert(ca), CA_KEY: pem_key(ca_key)}
    for role in roles:
        k = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(role)).issuer_name(ca_name)
                .public_key(k.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(usage(False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(role)]),
                               critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        out[f"{role}.pem"], out[f"{role}.key"] = pem_cert(cert), pem_key(k)
    return out


def copy_plan(cell: str, folder: str | os.PathLike, roles: Iterable[str]) -> list[str]:
    """What to copy where, in words (``armsm bus keys`` prints it)."""
    d = Path(folder)
    lines = [f"copy to each machine, into a folder DIR of its own (keys mode 0600), "
             f"{d / CA_CERT} and only the two files of the role it runs, and open the bus "
             f"there with zenoh://{cell}?tls=DIR:"]
    for r in roles:
        lines.append(f"  {r}: {d / CA_CERT} {d / (r + '.pem')} {d / (r + '.key')}")
    lines.append(f"keep {d / CA_KEY} off the cell's machines (it makes new credentials)")
    return lines
