"""A minimal ULog writer for tests, from PX4's ULog file format spec (dev_log/ulog_file_format).

A file is a 16-byte header (magic "ULog" 01 12 35, version 1, start time in µs), then
messages, each a 3-byte header (uint16 payload size, uint8 type) and its payload, little
endian: 'B' flag bits (first, fixed offset), 'F' formats ("name:type field;…"), 'I' info and
'P' parameters ("type key" then the value), then 'A' subscriptions (multi id, msg id, name)
and 'D' data (msg id, then the fields packed in format order, without padding).
pyulog must parse what this writes; that is what proves the format.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

PACK = {"uint64_t": "Q", "uint32_t": "I", "int32_t": "i", "uint8_t": "B", "float": "f", "bool": "?"}
"""struct codes of the ULog types used here."""

# uORB topics as PX4 defines them (msg/*.msg), the fields a calibration reads and a few more.
FORMATS = {
    "vehicle_rates_setpoint": [
        ("uint64_t", "timestamp"),
        ("float", "roll"),
        ("float", "pitch"),
        ("float", "yaw"),
        ("float[3]", "thrust_body"),
        ("bool", "reset_integral"),
    ],
    "vehicle_thrust_setpoint": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[3]", "xyz"),
    ],
    "vehicle_angular_velocity": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[3]", "xyz"),
        ("float[3]", "xyz_derivative"),
    ],
    "vehicle_acceleration": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[3]", "xyz"),
    ],
    "vehicle_land_detected": [
        ("uint64_t", "timestamp"),
        ("bool", "freefall"),
        ("bool", "ground_contact"),
        ("bool", "maybe_landed"),
        ("bool", "landed"),
    ],
}


def _message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _keyed(type_and_key: str, value: bytes) -> bytes:
    key = type_and_key.encode()
    return struct.pack("<B", len(key)) + key + value


def _codes(fields: list[tuple[str, str]]) -> str:
    out = "<"
    for tp, _ in fields:
        base, _, count = tp.partition("[")
        out += PACK[base] * (int(count.rstrip("]")) if count else 1)
    return out


def write_ulog(
    path: str | Path,
    topics: dict[str, dict[str, np.ndarray]],
    params: dict[str, float] | None = None,
) -> Path:
    """Write `topics` (name → field → values; arrays (N,) or (N, k) for float[k]) as a ULog.

    Every topic needs a `timestamp` (µs); data messages are written in timestamp order, as a
    logger would.
    """
    path = Path(path)
    start = min(int(np.min(d["timestamp"])) for d in topics.values())
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start))
    out += _message("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    for name in topics:
        spec = "".join(f"{tp} {field};" for tp, field in FORMATS[name])
        out += _message("F", f"{name}:{spec}".encode())
    out += _message("I", _keyed("char[12] sys_name", b"agilepe-test"))
    for key, value in (params or {}).items():
        out += _message("P", _keyed(f"float {key}", struct.pack("<f", value)))
    rows = []
    for msg_id, (name, data) in enumerate(topics.items()):
        out += _message("A", struct.pack("<BH", 0, msg_id) + name.encode())
        fields, codes = FORMATS[name], _codes(FORMATS[name])
        n = len(data["timestamp"])
        for i in range(n):
            values = []
            for tp, field in fields:
                v = data.get(field, np.zeros((n, 3)) if "[" in tp else np.zeros(n))[i]
                values += list(np.atleast_1d(v))
            vals = [int(x) if c in "QIiB" else bool(x) if c == "?" else float(x)
                    for x, c in zip(values, codes[1:])]  # fmt: skip
            payload = struct.pack("<H", msg_id) + struct.pack(codes, *vals)
            rows.append((int(data["timestamp"][i]), msg_id, _message("D", payload)))
    for _, _, msg in sorted(rows, key=lambda r: (r[0], r[1])):
        out += msg
    path.write_bytes(bytes(out))
    return path
