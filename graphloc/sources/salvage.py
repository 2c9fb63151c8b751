"""Salvaging a truncated log.

A recorder killed mid-write leaves a ROS 1 bag or an MCAP file without its index (ROS 1)
or summary and footer (MCAP), which rosbags needs to open it. Both formats are sequences
of self-describing records, so such a log is read front to back, record by record, up to
where the data breaks off. Raw records: (topic, msgtype, receive time ns, serialized bytes).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

RawRecord = tuple[str, str, int, bytes]


def _ros1_fields(buf: bytes) -> dict[str, bytes]:
    out, i = {}, 0
    while i + 4 <= len(buf):
        (n,) = struct.unpack_from("<I", buf, i)
        name, _, value = buf[i + 4:i + 4 + n].partition(b"=")
        out[name.decode("ascii", "replace")] = value
        i += 4 + n
    return out


def _ros1_records(data: bytes) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """(header fields, data) of each complete record; stops where the data breaks off."""
    i = 0
    while i + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, i)
        if i + 8 + hlen > len(data):
            return
        header = _ros1_fields(data[i + 4:i + 4 + hlen])
        (dlen,) = struct.unpack_from("<I", data, i + 4 + hlen)
        start = i + 8 + hlen
        if start + dlen > len(data) or "op" not in header:
            return
        yield header, data[start:start + dlen]
        i = start + dlen


def _decompress(kind: str, blob: bytes, size: int) -> bytes | None:
    if kind in ("none", ""):
        return blob
    try:
        if kind == "bz2":
            import bz2

            return bz2.decompress(blob)
        if kind == "lz4":
            import lz4.frame

            return lz4.frame.decompress(blob)
    except Exception:  # noqa: BLE001 - a damaged chunk: the caller stops there
        return None
    return None  # a compression we cannot read (e.g. zstd without zstandard)


def _ros1_type(name: str) -> str:
    pkg, _, typ = name.partition("/")
    return name if "/msg/" in name else f"{pkg}/msg/{typ}"


def scan_ros1(path: Path) -> Iterator[RawRecord]:
    magic = b"#ROSBAG V2.0\n"
    data = path.read_bytes()
    if not data.startswith(magic):
        return
    conns: dict[int, tuple[str, str]] = {}

    def walk(buf: bytes) -> Iterator[RawRecord]:
        for header, body in _ros1_records(buf):
            op = header["op"][:1]
            if op == b"\x07":  # connection
                (cid,) = struct.unpack("<I", header["conn"])
                info = _ros1_fields(body)
                conns[cid] = (header.get("topic", b"").decode(),
                              _ros1_type(info.get("type", b"").decode()))
            elif op == b"\x02":  # message data
                (cid,) = struct.unpack("<I", header["conn"])
                sec, nsec = struct.unpack("<II", header["time"])
                if cid in conns:
                    yield (*conns[cid], sec * 1_000_000_000 + nsec, body)
            elif op == b"\x05":  # chunk
                size = struct.unpack("<I", header.get("size", b"\0\0\0\0"))[0]
                inner = _decompress(header.get("compression", b"none").decode(), body, size)
                if inner is None:
                    return
                yield from walk(inner)

    yield from walk(data[len(magic):])


def _mcap_str(buf: bytes, i: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, i)
    return buf[i + 4:i + 4 + n].decode("utf-8", "replace"), i + 4 + n


def scan_mcap(path: Path) -> Iterator[RawRecord]:
    magic = b"\x89MCAP0\r\n"
    data = path.read_bytes()
    if not data.startswith(magic):
        return
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}

    def walk(buf: bytes, i: int) -> Iterator[RawRecord]:
        while i + 9 <= len(buf):
            op = buf[i]
            (n,) = struct.unpack_from("<Q", buf, i + 1)
            body = buf[i + 9:i + 9 + n]
            if len(body) < n:
                return
            i += 9 + n
            if op == 0x03:  # schema: id, name, encoding, data
                (sid,) = struct.unpack_from("<H", body, 0)
                schemas[sid], _ = _mcap_str(body, 2)
            elif op == 0x04:  # channel: id, schema id, topic, ...
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _mcap_str(body, 4)
                channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x05:  # message: channel, sequence, log time, publish time, data
                cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
                if cid in channels:
                    yield (*channels[cid], log_time, bytes(body[22:]))
            elif op == 0x06:  # chunk: start, end, size, crc, compression, records
                size = struct.unpack_from("<Q", body, 16)[0]
                kind, j = _mcap_str(body, 28)
                (m,) = struct.unpack_from("<Q", body, j)
                inner = _decompress(kind, body[j + 8:j + 8 + m], size)
                if inner is None:
                    return
                yield from walk(inner, 0)
            elif op == 0x02:  # footer: the end
                return

    yield from walk(data, len(magic))


def scan_log(path: Path) -> Iterator[RawRecord]:
    """The raw records of a ROS 1 bag or MCAP file read front to back, index or not."""
    if path.is_file() and path.suffix == ".bag":
        return scan_ros1(path)
    if path.is_file() and path.suffix == ".mcap":
        return scan_mcap(path)
    return iter(())
