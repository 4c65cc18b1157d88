"""Counts per unit from the box's ``/netftapi2.xml``, and the conversion to N and N·m.

RDT counts are in the box's *configured* units (``scfgfu``/``scfgtu``): divide forces by ``cfgcpf``
and torques by ``cfgcpt``, then convert the units. A box set to N·mm with cpt 1000 and one set to
N·m with cpt 1e6 give the same physical torque; hard-coding 1e6 or 1e9 is the classic 1000× error,
so when neither the XML nor an explicit override is available the driver refuses to start.

Parsing is pure (:func:`parse_netftapi2`); :func:`fetch_calibration` and :func:`set_rdt_rate` do
blocking HTTP with a timeout (call them from a thread in async code).
"""

from __future__ import annotations

import math
import urllib.error
import urllib.request
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from drivers.ati_netft import rdt
from drivers.ati_netft.errors import CalibrationError

MAX_RDT_RATE_HZ = 7000
"""The highest RDT output rate a Net F/T streams (``comrdtrate``, Hz)."""

LBF_N = 4.4482216152605
FORCE_UNITS_N: dict[str, float] = {
    "N": 1.0,
    "kN": 1000.0,
    "lbf": LBF_N,
    "klbf": 1000.0 * LBF_N,
    "kgf": 9.80665,
    "gf": 9.80665e-3,
}
"""Newtons per one unit of each force unit string the box reports (``scfgfu``)."""
TORQUE_UNITS_NM: dict[str, float] = {
    "Nm": 1.0,
    "N-m": 1.0,
    "N·m": 1.0,
    "Nmm": 1e-3,
    "N-mm": 1e-3,
    "N·mm": 1e-3,
    "kNm": 1000.0,
    "kN-m": 1000.0,
    "lbf-in": LBF_N * 0.0254,
    "lbfin": LBF_N * 0.0254,
    "lbf-ft": LBF_N * 0.3048,
    "lbfft": LBF_N * 0.3048,
    "kgf-cm": 9.80665e-2,
    "kgfcm": 9.80665e-2,
}
"""Newton-metres per one unit of each torque unit string the box reports (``scfgtu``)."""


@dataclass(frozen=True)
class Calibration:
    """How to turn counts into N and N·m.

    Attributes:
        counts_per_force: counts per one force unit (``cfgcpf``).
        counts_per_torque: counts per one torque unit (``cfgcpt``).
        force_unit: the box's force unit string (``scfgfu``), a key of ``FORCE_UNITS_N``.
        torque_unit: the box's torque unit string (``scfgtu``), a key of ``TORQUE_UNITS_NM``.
        rdt_rate_hz: the box's RDT output rate (``comrdtrate``), if known.
        rdt_buffer_size: records per datagram in buffered mode (``comrdtbsiz``), if known.
        source: where the numbers came from, for logs and status.
    """

    counts_per_force: float
    counts_per_torque: float
    force_unit: str = "N"
    torque_unit: str = "Nm"
    rdt_rate_hz: int | None = None
    rdt_buffer_size: int | None = None
    source: str = "config"

    def __post_init__(self) -> None:
        # inf would pass "> 0" and turn every reading into 0 N
        if not all(math.isfinite(c) and c > 0 for c in (self.counts_per_force, self.counts_per_torque)):
            raise CalibrationError(
                f"counts per force/torque must be positive and finite, got {self.counts_per_force}/{self.counts_per_torque}"
            )
        if self.force_unit not in FORCE_UNITS_N:
            raise CalibrationError(f"unknown force unit {self.force_unit!r}; known: {sorted(FORCE_UNITS_N)}")
        if self.torque_unit not in TORQUE_UNITS_NM:
            raise CalibrationError(f"unknown torque unit {self.torque_unit!r}; known: {sorted(TORQUE_UNITS_NM)}")
        if not all(math.isfinite(s) for s in (self.force_scale, self.torque_scale)):  # e.g. cpf 1e-320
            raise CalibrationError(
                f"counts per force/torque {self.counts_per_force}/{self.counts_per_torque} are too small: "
                "the N (N·m) per count would not be a finite number"
            )

    @property
    def force_scale(self) -> float:
        """N per count."""
        return FORCE_UNITS_N[self.force_unit] / self.counts_per_force

    @property
    def torque_scale(self) -> float:
        """N·m per count."""
        return TORQUE_UNITS_NM[self.torque_unit] / self.counts_per_torque

    def scales(self) -> tuple[float, float, float, float, float, float]:
        """Per-axis factors from counts to [N N N N·m N·m N·m]."""
        f, t = self.force_scale, self.torque_scale
        return (f, f, f, t, t, t)


def _text(root: ET.Element, tag: str) -> str | None:
    node = root.find(tag)
    return None if node is None or node.text is None else node.text.strip()


def parse_netftapi2(xml: bytes | str, source: str = "netftapi2.xml") -> Calibration:
    """Calibration from the text of ``/netftapi2.xml``.

    Raises:
        CalibrationError: not XML, or ``cfgcpf``/``cfgcpt``/``scfgfu``/``scfgtu`` missing or bad.
    """
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise CalibrationError(f"{source} is not valid XML: {exc}") from None
    except LookupError as exc:  # an unknown encoding in the XML declaration
        raise CalibrationError(f"{source} declares an unknown encoding: {exc}") from None
    except UnicodeError as exc:  # a str that cannot be encoded (lone surrogates)
        raise CalibrationError(f"{source} is not encodable text: {exc}") from None
    values = {tag: _text(root, tag) for tag in ("cfgcpf", "cfgcpt", "scfgfu", "scfgtu", "comrdtrate", "comrdtbsiz")}
    for tag in ("cfgcpf", "cfgcpt", "scfgfu", "scfgtu"):
        if not values[tag]:
            raise CalibrationError(f"{source} has no <{tag}>; cannot convert counts without it")
    try:
        cpf, cpt = float(values["cfgcpf"]), float(values["cfgcpt"])  # type: ignore[arg-type]
        rate = int(values["comrdtrate"]) if values["comrdtrate"] else None
        bsiz = int(values["comrdtbsiz"]) if values["comrdtbsiz"] else None
    except ValueError as exc:
        raise CalibrationError(f"{source} has a malformed number: {exc}") from None
    if rate is not None and not 1 <= rate <= MAX_RDT_RATE_HZ:
        raise CalibrationError(f"{source} has <comrdtrate> {rate}; the box streams at 1–{MAX_RDT_RATE_HZ} Hz "
                               "(set it on the box's Communication page, or with set_rdt_rate)")
    if bsiz is not None and not 1 <= bsiz <= rdt.MAX_RECORDS_PER_DATAGRAM:
        raise CalibrationError(f"{source} has <comrdtbsiz> {bsiz}; the RDT buffer holds 1–"
                               f"{rdt.MAX_RECORDS_PER_DATAGRAM} records")
    return Calibration(cpf, cpt, values["scfgfu"], values["scfgtu"], rate, bsiz, source)  # type: ignore[arg-type]


def fetch_calibration(host: str, http_port: int = 80, timeout_s: float = 2.0) -> Calibration:
    """GET ``http://host:port/netftapi2.xml`` and parse it (blocking, with a timeout)."""
    url = f"http://{host}:{http_port}/netftapi2.xml"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:  # noqa: S310 (the sensor's own page)
            body = response.read()
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        raise CalibrationError(
            f"cannot read {url} ({exc}); check the sensor address and that its web server is on, "
            "or set counts_per_force/counts_per_torque and the units in the config"
        ) from None
    return parse_netftapi2(body, source=url)


def resolve_calibration(
    host: str | None, http_port: int = 80, override: Calibration | None = None, timeout_s: float = 2.0
) -> Calibration:
    """The configured override if given, else the box's own numbers; never a guess."""
    if override is not None:
        return override
    if host is None:
        raise CalibrationError("no sensor host to read netftapi2.xml from and no calibration override configured")
    return fetch_calibration(host, http_port, timeout_s)


class _KeepRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args: object, **kwargs: object) -> None:
        return None  # surface the 302 itself


_NO_REDIRECT = urllib.request.build_opener(_KeepRedirect)


def set_rdt_rate(host: str, rate_hz: int, http_port: int = 80, timeout_s: float = 2.0) -> None:
    """Set the box's RDT output rate with one CGI request (``comm.cgi?comrdtrate=N``, 1–7000 Hz).

    The box answers a successful set with ``302 Found``; the redirect is not followed (its target
    page is irrelevant), and a 2xx or 3xx answer counts as success.
    """
    if not 1 <= rate_hz <= MAX_RDT_RATE_HZ:
        raise ValueError(f"the RDT output rate is 1–{MAX_RDT_RATE_HZ} Hz, got {rate_hz}")
    url = f"http://{host}:{http_port}/comm.cgi?comrdtrate={rate_hz}"
    try:
        with _NO_REDIRECT.open(url, timeout=timeout_s):
            pass
    except urllib.error.HTTPError as exc:
        if not 300 <= exc.code < 400:
            raise CalibrationError(f"{url} answered HTTP {exc.code}; the rate was not set") from None
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        raise CalibrationError(f"cannot reach {url} ({exc}); the rate was not set") from None
