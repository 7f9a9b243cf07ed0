"""Device URIs and the backend registry: ``scheme://target?key=value&...``, parsed once and
handed to the factory of the backend that the scheme names.

In the style of pyserial's ``serial_for_url`` (whose ``protocol_handler_packages`` map a URL's
scheme to a handler module): the scheme picks the backend, the rest is the backend's business.
Backends come from three places, looked up in this order:

1. ``register_arm`` / ``register_camera``: a factory registered by the program itself (it may
   override anything, e.g. in a test);
2. the built-in table below (``BUILTIN_ARMS``, ``BUILTIN_CAMERAS``: scheme -> "module:function"),
   imported on first use so that ``import hal`` stays cheap;
3. plugins: other installed packages declare backends as entry points in the groups
   ``armsm.arms`` and ``armsm.cameras`` (name = the scheme, value = "module:factory"; the
   factory takes a ``DeviceUri`` and returns an ``Arm`` / a camera), found with
   ``importlib.metadata`` the first time a scheme is not found in 1 or 2 (cached;
   ``refresh_plugins()`` looks again). A plugin cannot shadow a built-in scheme. A plugin that
   fails to import, whose factory fails with anything but a ``HalError`` or returns something
   that is not an arm, gives a ``UriError`` naming the plugin; it never affects other schemes.

An unknown scheme's ``UriError`` lists every known one (``backends(kind)`` returns them).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from hal.errors import HalError, UriError


@dataclass(frozen=True)
class DeviceUri:
    """A parsed device URI. ``target`` is everything between ``scheme://`` and ``?``."""

    raw: str
    scheme: str
    target: str
    options: dict[str, str] = field(default_factory=dict)

    def pop_options(self, spec: dict[str, Callable[[str], object]]) -> tuple[dict, dict[str, str]]:
        """Convert the options named in ``spec`` (key -> converter); return them and the rest.
        A number that is not finite (``nan``, ``inf``) is refused whatever the option."""
        known: dict = {}
        rest: dict[str, str] = {}
        for key, value in self.options.items():
            if key in spec:
                try:
                    known[key] = spec[key](value)
                except (TypeError, ValueError, OverflowError) as exc:
                    msg = f"{self.raw}: option {key}={value!r} is invalid ({exc})"
                    raise UriError(msg) from None
                if isinstance(known[key], float) and not math.isfinite(known[key]):
                    raise UriError(f"{self.raw}: option {key}={value!r} is not a finite number")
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


#: The built-in arm backends: scheme -> "module:function" (a factory taking a ``DeviceUri``).
BUILTIN_ARMS: dict[str, str] = {
    "dobot+serial": "hal.dobot.driver:open_serial",    # Dobot Magician, USB serial / pyserial URL
    "dobot+udp": "hal.dobot.driver:open_udp",          # Dobot Magician, WiFi module (UDP)
    "dofbot+i2c": "hal.dofbot.driver:open_i2c",        # Yahboom DOFBOT Pro on I2C (smbus2)
    "dofbot+serial": "hal.dofbot.driver:open_serial",  # Yahboom DOFBOT SE, serial
    "fake": "hal.fake:open_fake",                      # in-memory Magician or DOFBOT
    "sim": "hal.simworld:open_sim_arm",                # the closed-loop simulator's arm
}

#: The built-in camera backends: scheme -> "module:function".
BUILTIN_CAMERAS: dict[str, str] = {
    "opencv": "hal.camera:open_opencv",                # a camera through OpenCV's VideoCapture
    "recorded": "hal.camera:open_recorded",            # replays a recording
    "mcap": "hal.mcapcam:open_mcap",                   # replays a run recorded as MCAP
    "sim": "hal.simworld:open_sim_camera",             # a rendered scene (or a sim:// world's)
}

ARM_GROUP = "armsm.arms"  #: entry-point group of arm plugins
CAMERA_GROUP = "armsm.cameras"  #: entry-point group of camera plugins

Factory = Callable[[DeviceUri], object]


@dataclass(frozen=True)
class Backend:
    """One known backend: its ``scheme``, where its factory is (``ref``, "module:function", or
    the factory's name for a registered one) and its ``source``: ``"built-in"``,
    ``"registered"`` or ``"plugin <distribution> <version>"``."""

    scheme: str
    ref: str
    source: str


def load_ref(ref: str) -> Factory:
    """The object a ``"module:attribute"`` reference names (imported now)."""
    module, _, attr = ref.partition(":")
    obj: object = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj  # type: ignore[return-value]


def _check_scheme(scheme: str) -> str:
    s = str(scheme).strip().lower()
    if not s or "://" in s or "?" in s:
        raise UriError(f"{scheme!r} is not a URI scheme (e.g. 'so100+serial')")
    return s


class Registry:
    """The backends of one kind (``"arm"`` or ``"camera"``): registered factories, the
    built-in table and the plugins of the entry-point group ``group`` (see the module
    docstring for the order)."""

    def __init__(self, kind: str, group: str, builtins: dict[str, str],
                 check: Callable[[object], bool] | None = None) -> None:
        self.kind, self.group = kind, group
        self.builtins = builtins
        self.check = check  # does a plugin's factory return the right kind of thing?
        self.registered: dict[str, Factory] = {}
        self._plugins: dict[str, object] | None = None  # scheme -> EntryPoint, cached
        self._discovery_error = ""
        self._loaded: dict[str, Factory] = {}  # built-in scheme -> its imported factory
        self._loaded_plugins: dict[str, Factory] = {}

    def register(self, scheme: str, factory: Factory) -> None:
        """Make ``scheme`` URIs go to ``factory`` (before any built-in or plugin)."""
        if not callable(factory):
            raise TypeError(f"the factory for {scheme!r} is not callable: {factory!r}")
        self.registered[_check_scheme(scheme)] = factory

    def refresh_plugins(self) -> None:
        """Forget the plugins found so far; the next lookup asks ``importlib.metadata`` again."""
        self._plugins = None
        self._discovery_error = ""
        self._loaded_plugins.clear()

    def plugins(self) -> dict[str, object]:
        """The entry points of ``group`` by scheme (lower case), found once and cached; those
        that name a built-in scheme are left out (a plugin cannot shadow a built-in)."""
        if self._plugins is None:
            found: dict[str, object] = {}
            try:
                from importlib.metadata import entry_points

                for ep in entry_points(group=self.group):
                    scheme = ep.name.strip().lower()
                    if scheme and scheme not in self.builtins and scheme not in found:
                        found[scheme] = ep
            except Exception as exc:  # a malformed installed distribution: no plugins
                self._discovery_error = f"{type(exc).__name__}: {exc}"
            self._plugins = found
        return self._plugins

    def backends(self) -> dict[str, Backend]:
        """Every known backend by scheme, in lookup order (registered, built-in, plugins)."""
        out: dict[str, Backend] = {}
        for scheme, f in self.registered.items():
            out[scheme] = Backend(scheme, getattr(f, "__qualname__", repr(f)), "registered")
        for scheme, ref in self.builtins.items():
            out.setdefault(scheme, Backend(scheme, ref, "built-in"))
        for scheme, ep in self.plugins().items():
            out.setdefault(scheme, Backend(scheme, ep.value, f"plugin {_dist_of(ep)}"))
        return out

    def factory(self, uri: str) -> tuple[Factory, DeviceUri]:
        """The factory for ``uri``'s scheme and the parsed URI; ``UriError`` for an unknown
        scheme (listing the known ones) or a plugin that cannot be loaded."""
        parsed = parse_uri(uri)
        scheme = parsed.scheme
        if scheme in self.registered:
            return self.registered[scheme], parsed
        if scheme in self.builtins:
            if scheme not in self._loaded:
                self._loaded[scheme] = load_ref(self.builtins[scheme])
            return self._loaded[scheme], parsed
        ep = self.plugins().get(scheme)
        if ep is None:
            raise UriError(f"{uri!r}: unknown {self.kind} scheme {scheme!r} "
                           f"(known: {self._known()})")
        return self._plugin_factory(scheme, ep, uri), parsed

    def _known(self) -> str:
        parts = []
        for b in self.backends().values():
            parts.append(f"{b.scheme}://" + (f" ({b.source})" if b.source.startswith("plugin")
                                              else ""))
        text = ", ".join(parts) or "none"
        if self._discovery_error:
            text += f"; looking for plugins failed: {self._discovery_error}"
        return text

    def _plugin_factory(self, scheme: str, ep, uri: str) -> Factory:
        name = f"{self.kind} plugin {scheme!r} ({ep.value}, from {_dist_of(ep)})"
        fn = self._loaded_plugins.get(scheme)
        if fn is None:
            try:
                loaded = ep.load()
            except Exception as exc:
                raise UriError(f"{uri}: the {name} cannot be loaded: "
                               f"{type(exc).__name__}: {exc}") from exc
            if not callable(loaded):
                raise UriError(f"{uri}: the {name} is not callable ({loaded!r})")
            fn = self._loaded_plugins[scheme] = loaded
        check, kind = self.check, self.kind

        def open_plugin(uri: DeviceUri) -> object:
            try:
                obj = fn(uri)
            except HalError:
                raise
            except Exception as exc:
                raise UriError(f"{uri.raw}: the {name} failed: {type(exc).__name__}: "
                               f"{exc}") from exc
            if check is not None and not check(obj):
                close = getattr(obj, "close", None)
                if callable(close):
                    close()
                article = "an" if kind[0] in "aeiou" else "a"
                raise UriError(f"{uri.raw}: the {name} returned {type(obj).__name__}, "
                               f"not {article} {kind}")
            return obj

        return open_plugin


def _dist_of(ep) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "an unknown distribution"
    try:
        return f"{dist.metadata['Name']} {dist.version}"
    except Exception:  # a distribution without readable metadata
        return "an unnamed distribution"


def _is_arm(obj: object) -> bool:
    from hal.arm import Arm

    return isinstance(obj, Arm)


def _is_camera(obj: object) -> bool:
    return callable(getattr(obj, "read", None))


ARMS = Registry("arm", ARM_GROUP, BUILTIN_ARMS, _is_arm)
CAMERAS = Registry("camera", CAMERA_GROUP, BUILTIN_CAMERAS, _is_camera)
_REGISTRIES = {"arm": ARMS, "camera": CAMERAS}


def register_arm(scheme: str, factory: Factory) -> None:
    """Make ``open_arm`` hand URIs of ``scheme`` to ``factory`` (a ``DeviceUri`` -> ``Arm``
    callable); it takes precedence over built-ins and plugins."""
    ARMS.register(scheme, factory)


def register_camera(scheme: str, factory: Factory) -> None:
    """Make ``open_camera`` hand URIs of ``scheme`` to ``factory``."""
    CAMERAS.register(scheme, factory)


def backends(kind: str = "arm") -> dict[str, Backend]:
    """The known backends of ``kind`` (``"arm"`` or ``"camera"``) by scheme."""
    if kind not in _REGISTRIES:
        raise ValueError(f"kind must be 'arm' or 'camera', got {kind!r}")
    return _REGISTRIES[kind].backends()


def refresh_plugins() -> None:
    """Look for plugins again on the next lookup (after installing a package at run time)."""
    for reg in _REGISTRIES.values():
        reg.refresh_plugins()


def arm_factory(uri: str) -> tuple[Factory, DeviceUri]:
    """The arm factory for ``uri`` and the parsed URI (``UriError`` if there is none)."""
    return ARMS.factory(uri)


def camera_factory(uri: str) -> tuple[Factory, DeviceUri]:
    """The camera factory for ``uri`` and the parsed URI (``UriError`` if there is none)."""
    return CAMERAS.factory(uri)
