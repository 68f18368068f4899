"""pymavlink connection strings, checked before anything is opened.

pymavlink reports a mistyped URL as whatever its parser trips over
("invalid literal for int()", a DNS error, a file opened for writing);
:func:`check_url` names the problem instead. Accepted, as pymavlink reads them:
``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT``
(send to), ``udp:`` (= ``udpin:``), ``udpbcast:HOST:PORT``, ``tcp:HOST:PORT``
(connect), ``tcpin:HOST:PORT`` (listen), and a serial device ``/dev/ttyACM0`` or
``/dev/ttyACM0,921600`` (``COM3,57600`` on Windows).
"""

from __future__ import annotations

__all__ = ["check_url", "NETWORK_SCHEMES"]

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")


def check_url(url: str) -> str:
    """``url`` unchanged if pymavlink can open it as described above; ValueError naming the problem."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError("MAVLink URL is empty")
    scheme, sep, rest = url.partition(":")
    if sep and scheme in NETWORK_SCHEMES:
        host, sep, port = rest.rpartition(":")
        if not sep or not host:
            raise ValueError(f"MAVLink URL {url!r}: expected {scheme}:HOST:PORT (e.g. {scheme}:127.0.0.1:14540)")
        if not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"MAVLink URL {url!r}: port {port!r} is not a number in 1-65535")
        return url
    device, sep, baud = url.partition(",")
    if device.startswith("/dev/") or device.upper().startswith("COM"):
        if sep and (not baud.isdigit() or int(baud) <= 0):
            raise ValueError(f"MAVLink URL {url!r}: baud rate {baud!r} is not a positive number")
        return url
    raise ValueError(f"MAVLink URL {url!r}: expected one of {', '.join(s + ':HOST:PORT' for s in NETWORK_SCHEMES)} "
                     "or a serial device such as /dev/ttyACM0,921600")
