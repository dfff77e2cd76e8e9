"""Encode and strictly decode messages. Any bad input raises `ProtoError`, never anything else.

Codec choice (benchmarks/bench_codec.py): msgspec's typed msgpack against plain `msgpack` with a
hand-written schema check. Both produce and read the same bytes; msgspec validates types and
bounds while it parses, and was the faster of the two for an uplink frame (see README).
"""

from __future__ import annotations

import re
from typing import TypeVar

import msgspec
import numpy as np

from proto.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Command,
    LinkBatch,
    Message,
    StepReward,
    TruthBatch,
    Uplink,
    _Msg,
)

MAX_FRAME_BYTES = 1 << 20  # an uplink with 8192 columns is ~37 kB; nothing legitimate nears 1 MiB

M = TypeVar("M", bound=_Msg)


class ProtoError(ValueError):
    """A frame failed to decode. Names the message type, the field and the reason."""

    def __init__(self, message: str, field: str, reason: str):
        self.message = message
        self.field = field
        self.reason = reason
        super().__init__(f"{message}: field {field!r}: {reason}")


class _Peek(msgspec.Struct):
    """Reads only the schema version, tolerating everything else, to report version errors first."""

    h: _PeekHeader


class _PeekHeader(msgspec.Struct):
    v: int


_ENCODER = msgspec.msgpack.Encoder()
_DECODERS: dict[type, msgspec.msgpack.Decoder] = {t: msgspec.msgpack.Decoder(t) for t in MESSAGE_TYPES}
_ANY_DECODER = msgspec.msgpack.Decoder(Message)
_PEEK = msgspec.msgpack.Decoder(_Peek)
_TAGS = {t.__struct_config__.tag: t for t in MESSAGE_TYPES}
_PATH = re.compile(r"at `\$\.?([^`]*)`")
_UNKNOWN = re.compile(r"unknown field `([^`]*)`")


def encode(msg: _Msg) -> bytes:
    return _ENCODER.encode(msg)


def decode(
    cls: type[M],
    data: bytes | bytearray | memoryview,
    *,
    robot_id: str | None = None,
    ap_id: str | None = None,
) -> M:
    """Decode `data` as message type `cls`.

    `robot_id` (`ap_id`), when given, is the robot (AP) id taken from the key expression: a
    payload that names another one is rejected (a frame published on the wrong key is foreign,
    not just odd).
    """
    name = cls.__struct_config__.tag
    try:
        raw = bytes(data)
    except Exception as exc:  # noqa: BLE001 - any non-bytes input is a decode error by contract
        raise ProtoError(name, "<frame>", f"not bytes: {type(data).__name__}") from exc
    return _check(name, raw, _decode(name, _DECODERS[cls], raw), robot_id, ap_id)


def decode_any(data: bytes, *, robot_id: str | None = None, ap_id: str | None = None) -> Message:
    """Decode a frame of any message type (its `msg` tag says which)."""
    raw = bytes(data)
    msg = _decode("message", _ANY_DECODER, raw)
    return _check(msg.__struct_config__.tag, raw, msg, robot_id, ap_id)


def _decode(name: str, decoder: msgspec.msgpack.Decoder, raw: bytes) -> _Msg:
    if len(raw) > MAX_FRAME_BYTES:
        raise ProtoError(name, "<frame>", f"{len(raw)} bytes exceeds the {MAX_FRAME_BYTES}-byte bound")
    if not raw:
        raise ProtoError(name, "<frame>", "empty frame")
    try:
        return decoder.decode(raw)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        _raise_version_first(name, raw)
        raise ProtoError(name, *_field_and_reason(exc)) from None
    except RecursionError:
        raise ProtoError(name, "<frame>", "nesting too deep") from None
    except Exception as exc:  # noqa: BLE001 - the contract is: only ProtoError escapes
        raise ProtoError(name, "<frame>", f"undecodable: {type(exc).__name__}: {exc}") from None


def _raise_version_first(name: str, raw: bytes) -> None:
    try:
        version = _PEEK.decode(raw).h.v
    except Exception:  # noqa: BLE001 - no readable version: report the original error instead
        return
    if version != SCHEMA_VERSION:
        raise ProtoError(name, "h.v", f"unknown schema version {version}; this build reads {SCHEMA_VERSION}")


def _field_and_reason(exc: Exception) -> tuple[str, str]:
    text = str(exc)
    unknown = _UNKNOWN.search(text)
    path = _PATH.search(text)
    where = path.group(1) if path else ""
    if unknown:
        field = f"{where}.{unknown.group(1)}" if where else unknown.group(1)
        return field, "unknown field"
    reason = _PATH.sub("", text).rstrip(" -")
    return (where or "<frame>"), reason


def _check(name: str, raw: bytes, msg: _Msg, robot_id: str | None, ap_id: str | None = None) -> _Msg:
    if msg.h.v != SCHEMA_VERSION:
        raise ProtoError(name, "h.v", f"unknown schema version {msg.h.v}; this build reads {SCHEMA_VERSION}")
    for field, key_id in (("robot_id", robot_id), ("ap_id", ap_id)):
        payload_id = getattr(msg, field, None) if key_id is not None else None
        if payload_id is not None and payload_id != key_id:
            raise ProtoError(name, field, f"payload names {payload_id!r} but the key names {key_id!r}")
    if isinstance(msg, LinkBatch):
        seen: set[str] = set()
        for i, entry in enumerate(msg.links):
            if entry.robot_id in seen:
                raise ProtoError(name, f"links[{i}].robot_id", f"robot {entry.robot_id!r} appears twice")
            seen.add(entry.robot_id)
    if isinstance(msg, TruthBatch):
        robots: set[str] = set()
        for i, truth in enumerate(msg.truths):
            if truth.h.v != SCHEMA_VERSION or truth.h.run != msg.h.run:
                raise ProtoError(name, f"truths[{i}].h", "a truth of another schema version or run")
            if truth.robot_id in robots:
                raise ProtoError(name, f"truths[{i}].robot_id", f"robot {truth.robot_id!r} appears twice")
            robots.add(truth.robot_id)
    if isinstance(msg, Uplink):
        _check_array(name, "laser", msg.laser, msg.laser_n)
        _check_array(name, "camera", msg.camera, msg.camera_n)
    if isinstance(msg, Command) and msg.reward is not None:
        _check_reward(name, msg.reward, msg.h.tick)
    return msg


_NAV_TERMS = ("progress", "arrival", "obstacle", "laser", "linear", "angular")


def _check_reward(name: str, r: StepReward, tick: int) -> None:
    if r.tick > tick:
        raise ProtoError(name, "reward.tick", f"reward of tick {r.tick} in a message of tick {tick}")
    total = sum(getattr(r, t) for t in _NAV_TERMS) + r.network
    if abs(r.total - total) > 1e-6 * max(1.0, abs(total)):
        raise ProtoError(name, "reward.total", f"{r.total} is not the sum of its terms ({total})")


def _check_array(name: str, field: str, blob: bytes, declared_n: int) -> None:
    if len(blob) != 4 * declared_n:
        raise ProtoError(name, field, f"{len(blob)} bytes but {field}_n = {declared_n} float32 values")
    values = np.frombuffer(blob, dtype="<f4")
    if not np.isfinite(values).all():
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise ProtoError(name, field, f"non-finite value {values[bad]} at index {bad}")


def message_tag(cls: type[_Msg]) -> str:
    return cls.__struct_config__.tag


def message_type(tag: str) -> type[_Msg]:
    return _TAGS[tag]
