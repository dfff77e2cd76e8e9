"""Codec choice: round trip of an uplink frame (360 laser values, 1920 camera columns), µs/message.

Option A: msgspec typed msgpack (proto.codec). Option B: plain msgpack with a hand-written schema
check of the same strictness (types, bool-is-not-int, bounds, unknown fields, finite arrays).
Both write the same bytes; the benchmark checks that before timing.
"""

from __future__ import annotations

import json
import math
import sys
import time

import msgpack
import numpy as np
from machine import print_machine

from proto.codec import decode, encode
from proto.messages import Uplink
from proto.samples import sample_uplink
from proto.stamp import Stamper

HEADER = {"v": int, "run": str, "sender": str, "boot": int, "tick": int, "seq": int}
FLOATS = {
    "odom_x_m": 1e4, "odom_y_m": 1e4, "odom_yaw_rad": 1e3, "lv_mps": 100.0, "av_radps": 100.0,
    "imu_wz_radps": 100.0, "imu_ax_mps2": 1e3,
}  # fmt: skip
FIELDS = {"msg", "h", "robot_id", "laser_n", "laser", "camera_n", "camera", "cmd_seq", *FLOATS}


def handwritten_encode(up: Uplink) -> bytes:
    h = up.h
    doc = {
        "msg": "uplink",
        "h": {"v": h.v, "run": h.run, "sender": h.sender, "boot": h.boot, "tick": h.tick, "seq": h.seq},
        "robot_id": up.robot_id,
        **{k: getattr(up, k) for k in FLOATS},
        "laser_n": up.laser_n,
        "laser": up.laser,
        "camera_n": up.camera_n,
        "camera": up.camera,
        "cmd_seq": up.cmd_seq,
    }
    # msgspec writes fields in declaration order; keep the same order for byte equality.
    order = ["msg", "h", "robot_id", *FLOATS, "laser_n", "laser", "camera_n", "camera", "cmd_seq"]
    return msgpack.packb({k: doc[k] for k in order}, use_bin_type=True)


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**63


def handwritten_decode(blob: bytes) -> dict:
    doc = msgpack.unpackb(
        blob, raw=False, max_bin_len=1 << 16, max_str_len=4096, max_array_len=0, max_map_len=32, max_ext_len=0
    )
    if not isinstance(doc, dict) or set(doc) - FIELDS or doc.get("msg") != "uplink":
        raise ValueError("uplink: bad fields")
    h = doc["h"]
    if not isinstance(h, dict) or set(h) != set(HEADER):
        raise ValueError("uplink: h: bad fields")
    for k, t in HEADER.items():
        if (t is int and not _int(h[k])) or (t is str and not isinstance(h[k], str)):
            raise ValueError(f"uplink: h.{k}: bad type")
    for k, bound in FLOATS.items():
        v = doc[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > bound:
            raise ValueError(f"uplink: {k}: bad value")
    for k in ("laser", "camera"):
        n = doc[f"{k}_n"]
        if not _int(n) or not isinstance(doc[k], bytes) or len(doc[k]) != 4 * n:
            raise ValueError(f"uplink: {k}: bad length")
        if not np.isfinite(np.frombuffer(doc[k], "<f4")).all():
            raise ValueError(f"uplink: {k}: non-finite")
    return doc


def per_message_us(fn, n: int) -> float:
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    up = sample_uplink(Stamper("bench", "r0", boot=1), tick=42, columns=1920)
    wire = encode(up)
    assert handwritten_encode(up) == wire, "the two options must write the same bytes"
    assert decode(Uplink, wire) == up and handwritten_decode(wire)["laser_n"] == 360
    n = 3000
    a = per_message_us(lambda: decode(Uplink, encode(up)), n)
    b = per_message_us(lambda: handwritten_decode(handwritten_encode(up)), n)
    result = {
        "frame_bytes": len(wire),
        "msgspec_round_trip_us": round(a, 2),
        "msgpack_handwritten_round_trip_us": round(b, 2),
        "ratio_handwritten_over_msgspec": round(b / a, 2),
        "decision": "msgspec" if a <= b else "msgpack+handwritten",
    }
    print(f"uplink frame: {len(wire)} bytes (360 laser + 1920 camera float32)")
    print(f"{'option':<28}{'µs / round trip':>16}")
    print(f"{'msgspec typed msgpack':<28}{a:>16.2f}")
    print(f"{'msgpack + hand-written':<28}{b:>16.2f}")
    print(f"ratio hand-written / msgspec: {b / a:.2f}x  -> {result['decision']}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
