"""One strict JSON reader for every file format (gains files, uncertainty specs, PID gains).

    obj = read_json(path)               # StrictLoadError (a ValueError, one line) names the file

What `json` lets through and this refuses or marks, so that the format's own check can name the
field:

- duplicate keys: each object is a `StrictDict`; `first_duplicate(obj)` gives the dotted path of
  the first key that appears twice (`raise_duplicates` raises naming it);
- NaN / Infinity literals: parsed to `NonFinite` markers (or to float nan/inf with
  ``nonfinite="float"``, for formats whose checks refuse non-finite floats themselves);
- integers too long for a float (more than 308 digits; Python refuses more than 4300 digits with
  a message naming neither file nor field): parsed to `HugeInt` markers, also `NonFinite`;
- text that is not UTF-8, nesting too deep, a file that cannot be read.
No pickle, no eval.
"""
from __future__ import annotations

import json
import os

MAX_INT_DIGITS = 308  # 10**308 < 1.8e308, the largest float: every shorter integer converts


class StrictLoadError(ValueError):
    """A file that cannot be read as strict JSON; the message is one line and starts with the path."""


class NonFinite:
    """What a NaN/Infinity literal parses to, so that the check can name the field."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


class HugeInt(NonFinite):
    """An integer literal too long to be a float (kept as text; never converted)."""

    def __init__(self, text: str):
        digits = len(text.lstrip("-"))
        super().__init__(f"{text[:12]}... (an integer of {digits} digits)")
        self.digits = digits


class StrictDict(dict):
    duplicate: str | None = None  # the first key that appeared twice in this object


def _pairs(pairs):
    out = StrictDict()
    for k, v in pairs:
        if k in out and out.duplicate is None:
            out.duplicate = k
        out[k] = v
    return out


def _parse_int(text: str):
    return HugeInt(text) if len(text.lstrip("-")) > MAX_INT_DIGITS else int(text)


def loads(text: str, nonfinite: str = "marker"):
    """json.loads with StrictDict objects, HugeInt markers and NonFinite markers (or floats)."""
    const = NonFinite if nonfinite == "marker" else float
    return json.loads(text, parse_constant=const, parse_int=_parse_int, object_pairs_hook=_pairs)


def read_json(path, nonfinite: str = "marker"):
    """Parse the JSON file at path strictly (see the module docstring); StrictLoadError names the file."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise StrictLoadError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return loads(raw.decode("utf-8"), nonfinite)
    except UnicodeDecodeError as exc:
        raise StrictLoadError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise StrictLoadError(f"{path}: not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise StrictLoadError(f"{path}: not valid JSON: nested too deeply") from None


def _walk(obj, where: str = ""):
    """(dotted path, node) of obj and everything in it, depth first, parents before children."""
    yield where, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk(v, f"{where}.{k}" if where else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk(v, f"{where}[{i}]")


def first_duplicate(obj) -> str | None:
    """Dotted path of the first key that appears twice anywhere in obj (objects parsed by `loads`)."""
    for where, node in _walk(obj):
        dup = getattr(node, "duplicate", None) if isinstance(node, dict) else None
        if dup is not None:
            return f"{where}.{dup}" if where else dup
    return None


def check_keys(obj: dict, known, where: str = "", error=StrictLoadError) -> None:
    """Raise error naming obj's first duplicate, then first unknown, then first missing key (every
    key of `known` is required). where: the object's dotted path ('' for the top level)."""
    name = (lambda k: f"{where}.{k}") if where else str
    label = where or "the top level"
    dup = getattr(obj, "duplicate", None)
    if dup is not None:
        raise error(f"{name(dup)} appears twice")
    for k in obj:
        if k not in known:
            raise error(f"{name(k)} is an unknown key (known in {label}: {', '.join(known)})")
    for k in known:
        if k not in obj:
            raise error(f"{name(k)} is missing")


def check_time(value, where: str, error=StrictLoadError):
    """value as a datetime, or raise error: it must be an ISO 8601 time with a time zone."""
    import datetime
    text = json.dumps(value, default=str)  # as the file has it
    shown = text if len(text) <= 40 else text[:37] + "..."
    try:
        t = datetime.datetime.fromisoformat(value)
    except (TypeError, ValueError):
        raise error(f"{where} = {shown} is not an ISO 8601 time") from None
    if t.tzinfo is None:
        raise error(f"{where} = {shown} has no time zone")
    return t


def raise_duplicates(obj, path, error=StrictLoadError) -> None:
    """Raise error("PATH: KEY appears twice") for the first duplicate key in obj."""
    dup = first_duplicate(obj)
    if dup is not None:
        raise error(f"{os.fspath(path)}: {dup} appears twice")
