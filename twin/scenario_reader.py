"""The reader behind `twin.scenario.parse_scenario`: typed look-ups into a parsed TOML document that
collect every problem (one line each, naming source and key) instead of stopping at the first one,
so that `darwin scenario check` prints them all.
"""

from __future__ import annotations

import math
from typing import Any


class _Reader:
    def __init__(self, source: str):
        self.source = source
        self.problems: list[str] = []

    def fail(self, key: str, message: str) -> None:
        self.problems.append(f"{self.source}: {key}: {message}")

    def table(self, doc: dict[str, Any], key: str, path: str, allowed: set[str]) -> dict[str, Any]:
        value = doc.get(key, {})
        full = f"{path}{key}"
        if not isinstance(value, dict):
            self.fail(full, f"expected a table, got {type(value).__name__}")
            return {}
        self.unknown(value, full, allowed)
        return value

    def unknown(self, doc: dict[str, Any], path: str, allowed: set[str]) -> None:
        for key in doc:
            if key not in allowed:
                self.fail(f"{path}.{key}" if path else key, f"unknown key; allowed: {sorted(allowed)}")

    def number(
        self, doc: dict[str, Any], key: str, path: str, default: float | None, lo: float, hi: float
    ) -> float:
        full = f"{path}.{key}" if path else key
        if key not in doc:
            if default is None:
                self.fail(full, f"missing; expected a number in [{lo}, {hi}]")
                return lo
            return default
        value = doc[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(full, f"bad value {value!r}: expected a number in [{lo}, {hi}]")
            return default if default is not None else lo
        if not math.isfinite(value) or not lo <= value <= hi:
            self.fail(full, f"bad value {value!r}: allowed range [{lo}, {hi}]")
            return default if default is not None else lo
        return float(value)

    def integer(self, doc: dict[str, Any], key: str, path: str, default: int, lo: int, hi: int) -> int:
        full = f"{path}.{key}" if path else key
        value = doc.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            self.fail(full, f"bad value {value!r}: expected an integer in [{lo}, {hi}]")
            return default
        return value

    def string(
        self, doc: dict[str, Any], key: str, path: str, default: str | None, choices: tuple[str, ...] = ()
    ) -> str:
        full = f"{path}.{key}" if path else key
        if key not in doc:
            if default is None:
                self.fail(full, "missing; expected a string")
                return ""
            return default
        value = doc[key]
        if not isinstance(value, str) or not value or len(value) > 64:
            self.fail(full, f"bad value {value!r}: expected a non-empty string of at most 64 characters")
            return default or ""
        if choices and value not in choices:
            self.fail(full, f"bad value {value!r}: allowed {list(choices)}")
            return default or choices[0]
        return value

    def array(self, doc: dict[str, Any], key: str, path: str, max_len: int) -> list[dict[str, Any]]:
        full = f"{path}.{key}" if path else key
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(full, "expected an array of tables")
            return []
        if len(value) > max_len:
            self.fail(full, f"{len(value)} entries; at most {max_len} allowed")
            return value[:max_len]
        return value
