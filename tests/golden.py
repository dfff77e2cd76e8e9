"""Portable golden records: frozen inputs, discrete outputs exactly, floats within a stated tolerance.

numpy picks its `sin`, `cos`, `exp` ... kernels by CPU feature (AVX-512, AVX2, plain x86-64-v2), and
the kernels differ by an ulp or a few; torch's ATen and oneDNN pick theirs the same way. A digest of
floats therefore only holds on the machine that made it. A golden record here is instead:

- the inputs, frozen as data under tests/data/ (`save_arrays` / `load_arrays`), so that a change of
  twin.sensors, or a CPU whose `sin` rounds otherwise, does not change what the code under test gets;
- the outputs, split by `flatten` into a *discrete skeleton* (types, ints, bools, strings, ids,
  array shapes and integer arrays: compared exactly, line by line) and *floats per quantity* (the
  field name they sit under: compared within the tolerance the test states for that quantity);
- the numpy / torch versions and CPU features it was made with (`machine()`);
- a bit-exact digest (every float as float.hex), checked only by tests marked `bitexact`, which the
  default run leaves out (`pytest -m bitexact` runs them: speed work on one machine).

Re-record a golden (only at a commit whose outputs are known good) with its module's `--record`,
e.g. `python -m tests.test_detect_golden --record`, or every golden at once with
`python -m tests.golden --record`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import sys
from collections.abc import Iterable
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "data"
GOLDEN_MODULES = ("tests.test_detect_golden", "tests.test_twin_instance", "tests.test_env_golden")


# -- the machine a record was made on --------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> list[str]:
    """The CPU's vector flags that change which kernels run (avx2, avx512*, amx*), from /proc/cpuinfo."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return sorted(
                    f for f in flags if f in ("avx", "avx2", "fma") or f.startswith(("avx512", "amx"))
                )
    except OSError:
        pass
    return []


def numpy_simd() -> dict[str, list[str]]:
    """numpy's dispatch groups: the baseline, those it found and uses, those it lacks or was told to
    hide (NPY_DISABLE_CPU_FEATURES)."""
    from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__

    used = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    return {
        "baseline": list(__cpu_baseline__),
        "used": used,
        "not_used": [f for f in __cpu_dispatch__ if f not in used],
    }


def machine() -> dict[str, Any]:
    """What a record was made with: versions, CPU and the kernels each library dispatches to."""
    out: dict[str, Any] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_model": cpu_model(),
        "cpu_flags": cpu_flags(),
        "numpy_simd": numpy_simd(),
    }
    for var in ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA"):
        if os.environ.get(var):
            out[var] = os.environ[var]
    try:
        import torch

        out["torch"] = torch.__version__
        out["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except ImportError:  # the records of pure-numpy code do not need torch
        out["torch"] = None
    return out


def machine_line() -> str:
    m = machine()
    simd = m["numpy_simd"]
    hidden = (
        f" (NPY_DISABLE_CPU_FEATURES={m['NPY_DISABLE_CPU_FEATURES']})"
        if "NPY_DISABLE_CPU_FEATURES" in m
        else ""
    )
    return (
        f"cpu: {m['cpu_model']}; flags {' '.join(m['cpu_flags']) or '-'}; numpy {m['numpy']} dispatches "
        f"{' '.join(simd['baseline'] + simd['used'])}{hidden}; torch {m['torch']} ATen "
        f"{m.get('torch_cpu_capability')}; oneDNN max ISA {m.get('ONEDNN_MAX_CPU_ISA', 'all')}"
    )


# -- frozen inputs -------------------------------------------------------------------------------------


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Many small named arrays as one compressed .npz of a few members: the arrays of each kind
    (float, int, bool, str ...) end to end, with each name's kind, offset and shape beside them
    (a member per name would cost more in zip headers than the data)."""
    names = list(arrays)
    kinds = sorted({arrays[k].dtype.kind + str(arrays[k].dtype.itemsize if arrays[k].dtype.kind != "U" else "")
                    for k in names})  # fmt: skip
    kind_of = {k: arrays[k].dtype.kind + str(arrays[k].dtype.itemsize if arrays[k].dtype.kind != "U" else "")
               for k in names}  # fmt: skip
    ndim = max((arrays[k].ndim for k in names), default=0)
    meta = np.zeros((len(names), 2 + ndim + 1), dtype=np.int64)  # kind, offset, ndim, shape...
    members: dict[str, np.ndarray] = {"names": np.array(names, dtype=np.str_), "kinds": np.array(kinds)}
    for g, kind in enumerate(kinds):
        offset, parts = 0, []
        for i, k in enumerate(names):
            if kind_of[k] == kind:
                a = np.asarray(arrays[k])
                meta[i, :3] = (g, offset, a.ndim)
                meta[i, 3 : 3 + a.ndim] = a.shape
                parts.append(a.ravel())
                offset += a.size
        members[f"data{g}"] = np.concatenate(parts)
    members["meta"] = meta
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        np.savez_compressed(f, **members)


def load_arrays(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: the golden's frozen data (record them with --record)")
    with np.load(path, allow_pickle=False) as z:
        names, meta = z["names"].tolist(), z["meta"]
        data = [z[f"data{g}"] for g in range(len(z["kinds"]))]
    out = {}
    for k, (g, offset, nd, *shape) in zip(names, meta.tolist(), strict=True):
        shape = tuple(shape[:nd])
        out[k] = data[g][offset : offset + math.prod(shape)].reshape(shape)
    return out


RANGE_STEP_M = 1e-3  # frozen ranges are whole millimetres, as the LDS-01 and RealSense report them


def pack_ranges(key: str, a: np.ndarray) -> dict[str, np.ndarray]:
    """Range readings (laser, camera) as whole millimetres: the sensors' own resolution, a tenth of
    their 1 cm noise, which detection cannot tell apart. Stored as the byte planes of int32 (high
    bytes together), so that the noise is what the file holds: about 0.7 byte a reading instead of
    4. A frame that held float32 values (what the wire carries) is marked so and read back as
    float32 values again; the caps (3.5 m, 100 m) and zeros come back exactly."""
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)) or np.abs(a).max(initial=0.0) > 2e5:
        raise ValueError(f"{key}: ranges must be finite and below 200 km to freeze")
    wire = bool(np.array_equal(a.astype(np.float32).astype(np.float64), a))
    q = np.rint(a / RANGE_STEP_M).astype("<i4")
    return {
        key: q.reshape(-1).view(np.uint8).reshape(-1, 4).T.copy(),
        f"{key}|shape": np.array(a.shape),
        f"{key}|wire": np.array(wire),
    }


def unpack_ranges(z: dict[str, np.ndarray], key: str) -> np.ndarray | None:
    """The float64 ranges `pack_ranges` froze (None if the key was not frozen). q / 1000 is one IEEE
    division, correctly rounded on every CPU: the nearest float64 to the decimal."""
    if key not in z:
        return None
    q = z[key].T.copy().view("<i4").reshape(tuple(z[f"{key}|shape"].tolist()))
    a = q.astype(np.float64) / round(1 / RANGE_STEP_M)
    return a.astype(np.float32).astype(np.float64) if bool(z[f"{key}|wire"]) else a


# -- outputs: discrete skeleton + floats per quantity ---------------------------------------------------


@dataclass
class Flat:
    """A value split into what must match exactly and the floats that may move by a tolerance."""

    lines: list[str]
    floats: dict[str, list[float]]

    def quantity_arrays(self) -> dict[str, np.ndarray]:
        return {q: np.asarray(v, dtype=np.float64) for q, v in self.floats.items()}


def _fields_of(v: Any) -> Iterable[tuple[str, Any]]:
    if is_dataclass(v) and not isinstance(v, type):
        return ((f.name, getattr(v, f.name)) for f in fields(v))
    return sorted(v.items(), key=lambda kv: str(kv[0]))


def _shape(a: np.ndarray) -> str:
    return "x".join(str(n) for n in a.shape)


def flatten(value: Any, quantity: str = "value") -> Flat:
    """Splits `value` (dataclasses, dicts, lists, tuples, numpy arrays and scalars) into skeleton tokens
    and floats; a float's quantity is the name of the field or key it sits under, with its dtype."""
    flat = Flat([], {})
    tokens: list[str] = []

    def walk(v: Any, q: str) -> None:
        if isinstance(v, bool | np.bool_):
            tokens.append(f"{type(v).__name__}:{bool(v)}")
        elif isinstance(v, float | np.floating):  # includes np.float64, a float subclass
            key = f"{q}:{np.dtype(type(v)).name if isinstance(v, np.floating) else 'float64'}"
            tokens.append(f"{type(v).__name__}~{key}")
            flat.floats.setdefault(key, []).append(float(v))
        elif isinstance(v, int | np.integer | str | bytes) or v is None:
            tokens.append(f"{type(v).__name__}:{v!r}")
        elif isinstance(v, np.ndarray):
            if v.dtype.kind == "f":
                key = f"{q}:{v.dtype.name}"
                tokens.append(f"{v.dtype.str}[{_shape(v)}]~{key}")
                flat.floats.setdefault(key, []).extend(np.ravel(v).astype(np.float64).tolist())
            else:
                digest = hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
                tokens.append(f"{v.dtype.str}[{_shape(v)}]:{digest}")
        elif isinstance(v, list | tuple):
            tokens.append(f"{type(v).__name__}[{len(v)}](")
            for item in v:
                walk(item, q)
            tokens.append(")")
        elif isinstance(v, dict) or is_dataclass(v):
            tokens.append(f"{type(v).__name__}(")
            for k, item in _fields_of(v):
                tokens.append(f"{k}=")
                walk(item, str(k))
            tokens.append(")")
        else:
            raise TypeError(f"flatten: no rule for {type(v).__name__} under {q!r}")

    walk(value, quantity)
    flat.lines.append(" ".join(tokens))
    return flat


def flatten_many(values: Iterable[tuple[str, Any]]) -> Flat:
    """One skeleton line per (label, value), the floats of all of them pooled per quantity."""
    out = Flat([], {})
    for label, v in values:
        f = flatten(v)
        out.lines.append(f"{label}: {f.lines[0]}")
        for q, xs in f.floats.items():
            out.floats.setdefault(q, []).extend(xs)
    return out


def exact_text(value: Any) -> str:
    """The value exactly, every float as float.hex with its type: what the bit-exact digest hashes."""
    f = flatten(value)
    it = {q: iter(xs) for q, xs in f.floats.items()}
    out = []
    for tok in f.lines[0].split(" "):
        if "~" in tok:
            head, key = tok.split("~", 1)
            n = (
                1
                if "[" not in head
                else math.prod(int(s) for s in head[head.index("[") + 1 : -1].split("x") if s)
            )
            tok = head + ":" + ",".join(next(it[key]).hex() for _ in range(n))
        out.append(tok)
    return " ".join(out)


def digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# -- tolerances ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Tol:
    """|now - golden| <= abs_tol, per quantity; `why` says why that bound (kept in the test, as data)."""

    abs_tol: float
    why: str


def ulps(a: np.ndarray, b: np.ndarray, dtype: str) -> np.ndarray:
    """Distance in units in the last place of `dtype` (float32 quantities are measured in float32 ulps)."""
    dt = np.dtype(dtype)
    a, b = a.astype(dt), b.astype(dt)
    scale = np.spacing(np.maximum(np.abs(a), np.abs(b))).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(a.astype(np.float64) - b.astype(np.float64)) / scale
    return np.where((a == b) | (np.isnan(a) & np.isnan(b)), 0.0, d)


def compare_floats(
    golden: dict[str, np.ndarray], now: dict[str, np.ndarray], tolerances: dict[str, Tol]
) -> tuple[list[str], dict[str, tuple[float, float]]]:
    """(problems, {quantity: (max |diff|, max ulps)}) of two sets of float quantities."""
    problems, stats = [], {}
    for key in sorted(set(golden) | set(now)):
        if key not in golden or key not in now:
            problems.append(f"quantity {key} is only in the {'golden' if key in golden else 'new'} outputs")
            continue
        name, dtype = key.rsplit(":", 1)
        tol = tolerances.get(name)
        if tol is None:
            problems.append(f"no tolerance stated for quantity {name!r}: add it to the test's TOLERANCES")
            continue
        g, n = golden[key], now[key]
        if g.shape != n.shape:
            problems.append(f"{key}: {n.size} values, the golden has {g.size}")
            continue
        same_special = (np.isnan(g) & np.isnan(n)) | (np.isinf(g) & (g == n))
        diff = np.where(same_special, 0.0, np.abs(n - g))
        diff = np.where(np.isnan(diff), np.inf, diff)
        worst = float(diff.max(initial=0.0))
        stats[key] = (worst, float(ulps(g, n, dtype).max(initial=0.0)))
        if worst > tol.abs_tol:
            i = int(np.argmax(diff))
            problems.append(
                f"{key}: {int((diff > tol.abs_tol).sum())} values beyond {tol.abs_tol:g} ({tol.why}); "
                f"worst #{i}: golden {g[i]!r}, now {n[i]!r}"
            )
    return problems, stats


def compare_lines(golden: list[str], now: list[str]) -> str | None:
    """The first differing skeleton line, or None."""
    if golden == now:
        return None
    for i, (g, n) in enumerate(zip(golden, now, strict=False)):
        if g != n:
            return f"line {i}: golden {g[:300]!r}\n   now {n[:300]!r}"
    return f"{len(now)} lines, the golden has {len(golden)}"


# -- one golden file: made_with + per case the skeleton, floats and exact digest -------------------------


class Golden:
    """A record under tests/: `<name>.json` (made_with, per case the skeleton digest and bit-exact
    digest, plus a summary) and tests/data/<name>_outputs.npz (skeleton lines and floats)."""

    def __init__(self, name: str):
        self.name = name
        self.json_path = Path(__file__).resolve().parent / f"{name}.json"
        self.npz_path = DATA_DIR / f"{name}_outputs.npz"

    def write(
        self, cases: dict[str, Flat], exact: dict[str, str], summary: dict[str, Any] | None = None
    ) -> None:
        doc = {
            "made_with": machine(),
            "how_to_record": "python -m tests.golden --record (or the test module's --record)",
            "cases": {
                k: {"discrete": digest("\n".join(f.lines)), "bitexact": exact[k]}
                for k, f in sorted(cases.items())
            },
        }
        if summary is not None:
            doc["summary"] = summary
        self.json_path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        arrays = {}
        for k, f in cases.items():
            arrays[f"{k}|lines"] = np.frombuffer("\n".join(f.lines).encode(), dtype=np.uint8)
            for q, a in f.quantity_arrays().items():
                arrays[f"{k}|{q}"] = a.astype(q.rsplit(":", 1)[1])  # float32 quantities as float32
        save_arrays(self.npz_path, arrays)

    def doc(self) -> dict[str, Any]:
        return json.loads(self.json_path.read_text(encoding="utf-8"))

    def check(
        self, now: dict[str, Flat], tolerances: dict[str, Tol]
    ) -> tuple[list[str], dict[str, tuple[float, float]]]:
        """Problems (case by case) and the worst difference per quantity over all cases."""
        doc = self.doc()
        arrays = load_arrays(self.npz_path)
        problems: list[str] = []
        if sorted(now) != sorted(doc["cases"]):
            problems.append(
                f"the set of cases changed: new {sorted(set(now) - set(doc['cases']))[:5]}, "
                f"gone {sorted(set(doc['cases']) - set(now))[:5]}"
            )
        worst: dict[str, tuple[float, float]] = {}
        for k in sorted(set(now) & set(doc["cases"])):
            lines = arrays[f"{k}|lines"].tobytes().decode().split("\n")
            d = compare_lines(lines, now[k].lines)
            if d is not None:
                problems.append(f"{k}: discrete outputs differ at {d}")
                continue
            g = {
                key.split("|", 1)[1]: a.astype(np.float64)
                for key, a in arrays.items()
                if key.startswith(f"{k}|") and not key.endswith("|lines")
            }
            p, stats = compare_floats(g, now[k].quantity_arrays(), tolerances)
            problems.extend(f"{k}: {x}" for x in p)
            for q, (a, u) in stats.items():
                wa, wu = worst.get(q, (0.0, 0.0))
                worst[q] = (max(wa, a), max(wu, u))
        return problems, worst

    def check_exact(self, exact: dict[str, str]) -> list[str]:
        doc = self.doc()
        moved = [k for k, d in exact.items() if doc["cases"].get(k, {}).get("bitexact") != d]
        if not moved:
            return []
        made = doc["made_with"]
        return [
            f"{len(moved)} of {len(exact)} cases differ bit for bit, e.g. {moved[:5]}; the record was made on "
            f"{made['cpu_model']} with numpy {made['numpy']} dispatching {made['numpy_simd']['used']} "
            f"(this machine: {machine_line()}); a bit-exact digest holds on its own machine only"
        ]

    def record_or_check(
        self,
        cases: dict[str, Flat],
        exact: dict[str, str],
        tolerances: dict[str, Tol],
        record: bool,
        summary: dict[str, Any] | None = None,
    ) -> int:
        """A golden module's command line: re-record, or check and print the worst differences."""
        if record:
            self.write(cases, exact, summary)
            print(f"recorded {len(cases)} cases in {self.json_path} on {machine_line()}")
            return 0
        problems, worst = self.check(cases, tolerances)
        print(f"{len(cases)} cases, {len(problems)} problems; worst differences from the record:")
        print(report(worst))
        print("\n".join(problems[:20]))
        return 1 if problems else 0

    def assert_matches(self, cases: dict[str, Flat], tolerances: dict[str, Tol], what: str) -> None:
        problems, _ = self.check(cases, tolerances)
        assert not problems, f"{what} in {len(problems)} places:\n" + "\n".join(problems[:10])


def report(worst: dict[str, tuple[float, float]]) -> str:
    return "\n".join(f"  {q:32s} max |diff| {a:.3g}  max {u:.3g} ulps" for q, (a, u) in sorted(worst.items()))


def main(argv: list[str] | None = None) -> int:
    import argparse
    import importlib

    ap = argparse.ArgumentParser(description="record or check every golden record at once")
    ap.add_argument("--record", action="store_true", help="re-record every golden's outputs on this machine")
    args = ap.parse_args(argv)
    rc = 0
    for name in GOLDEN_MODULES:
        mod = importlib.import_module(name)
        rc |= mod.main(["--record"] if args.record else [])
    return rc


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    sys.exit(main())
