"""Device URIs: ``scheme://target?key=value&...``, parsed once and handed to a backend factory.

In the style of pyserial's ``serial_for_url``: the scheme picks the backend, the rest is the
backend's business. Backends register a factory with ``register_arm`` / ``register_camera``;
``hal.open_arm`` and ``hal.open_camera`` look the scheme up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from hal.errors import UriError


@dataclass(frozen=True)
class DeviceUri:
    """A parsed device URI. ``target`` is everything between ``scheme://`` and ``?``."""

    raw: str
    scheme: str
    target: str
    options: dict[str, str] = field(default_factory=dict)

    def pop_options(self, spec: dict[str, Callable[[str], object]]) -> tuple[dict, dict[str, str]]:
        """Convert the options named in ``spec`` (key -> converter); return them and the rest."""
        known: dict = {}
        rest: dict[str, str] = {}
        for key, value in self.options.items():
            if key in spec:
                try:
                    known[key] = spec[key](value)
                except (TypeError, ValueError) as exc:
                    msg = f"{self.raw}: option {key}={value!r} is invalid ({exc})"
                    raise UriError(msg) from None
            else:
                rest[key] = value
        return known, rest

    def options_as(self, spec: dict[str, Callable[[str], object]]) -> dict:
        """Like ``pop_options`` but every option must be in ``spec``."""
        known, rest = self.pop_options(spec)
        if rest:
            allowed = ", ".join(sorted(spec)) or "none"
            raise UriError(
                f"{self.raw}: unknown option(s) {', '.join(sorted(rest))} (allowed: {allowed})"
            )
        return known


def parse_uri(uri: str) -> DeviceUri:
    """Split ``scheme://target?options``. The target may itself be a URL (``socket://h:p``)."""
    if not isinstance(uri, str) or "://" not in uri:
        raise UriError(f"{uri!r} is not a device URI (expected scheme://...)")
    scheme, _, rest = uri.partition("://")
    scheme = scheme.strip().lower()
    if not scheme:
        raise UriError(f"{uri!r} has no scheme")
    target, _, query = rest.partition("?")
    try:
        options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)))
    except ValueError:
        raise UriError(f"{uri!r}: cannot parse the options {query!r}") from None
    return DeviceUri(raw=uri, scheme=scheme, target=target, options=options)


def serial_target(uri: DeviceUri, rest: dict[str, str], example: str) -> str:
    """The serial port of a ``<arm>+serial://`` URI: a device path, or any pyserial URL
    (``socket://h:p``, ``spy://...``) to which the options the driver did not take (``rest``)
    are handed back; for a plain path, leftover options are an error. ``example`` is shown when
    no port is given."""
    target = uri.target
    if not target:
        raise UriError(f"{uri.raw}: no serial port given (e.g. {example})")
    if "://" in target:
        if rest:
            target += "?" + "&".join(f"{k}={v}" for k, v in rest.items())
    elif rest:
        raise UriError(f"{uri.raw}: unknown option(s) {', '.join(sorted(rest))}")
    return target


def parse_bool(text: str) -> bool:
    """``1/true/yes/on`` or ``0/false/no/off`` (case-insensitive)."""
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"expected a boolean, got {text!r}")


_ARMS: dict[str, Callable[[DeviceUri], object]] = {}
_CAMERAS: dict[str, Callable[[DeviceUri], object]] = {}


def register_arm(scheme: str, factory: Callable[[DeviceUri], object]) -> None:
    """Make ``open_arm`` hand URIs of ``scheme`` to ``factory``."""
    _ARMS[scheme.lower()] = factory


def register_camera(scheme: str, factory: Callable[[DeviceUri], object]) -> None:
    """Make ``open_camera`` hand URIs of ``scheme`` to ``factory``."""
    _CAMERAS[scheme.lower()] = factory


def _lookup(kind: str, table: dict, uri: str) -> tuple[Callable[[DeviceUri], object], DeviceUri]:
    parsed = parse_uri(uri)
    factory = table.get(parsed.scheme)
    if factory is None:
        known = ", ".join(f"{s}://" for s in sorted(table)) or "none"
        raise UriError(f"{uri!r}: unknown {kind} scheme {parsed.scheme!r} (known: {known})")
    return factory, parsed


def arm_factory(uri: str) -> tuple[Callable[[DeviceUri], object], DeviceUri]:
    return _lookup("arm", _ARMS, uri)


def camera_factory(uri: str) -> tuple[Callable[[DeviceUri], object], DeviceUri]:
    return _lookup("camera", _CAMERAS, uri)
