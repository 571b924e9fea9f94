"""The command line's vocabulary: one name, one format and one unit-aware parser per idea.

Every option that holds a quantity is parsed here, so that the same idea reads the same way in
every command (the table is ``docs/cli.md``):

* a quantity is a number with an optional unit of its kind, ``"100 mm/s"``, ``"0.2 m/s"``,
  ``"20 s"``, ``"5 kHz"`` (the units of :data:`rx90.config.KINDS`); a bare number is in the unit
  the option's help states (mm/s for a path speed, mm for a corner radius, s for a time, Hz for
  a frequency), never silently SI;
* a list of numbers is comma-separated, ``V1,V2,...``, or an inclusive range ``START:STOP:STEP``
  (one unit after the last number applies to all: ``100:500:50 mm/s``); a list of files is the
  option repeated (``--data a --data b``);
* a time window is ``START:END`` (``12.5:40``, ``20 s:50 s``, ``500 ms:2 s``), repeatable.

Old spellings of renamed options keep working for one release: :func:`rewrite_deprecated` turns
them into the new ones before the command parses its arguments and prints one ``warning:`` line
per old spelling on stderr (:data:`DEPRECATED` lists them). Every parser raises
:class:`~rx90.errors.Rx90Error` naming the option and what was expected.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Callable, Sequence

from rx90.errors import Rx90Error

_BARE = re.compile(r"^\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*$")
_TRAILING_UNIT = re.compile(r"^(.*?\d\.?)\s*([A-Za-z/^.·][A-Za-z/^.·0-9]*)\s*$")


def _unit_factor(kind: str, unit: str) -> float:
    from rx90.config import KINDS  # pydantic and YAML only when a quantity is parsed (``rx90 --help`` stays light)

    return KINDS[kind].units[unit.lower().replace("·", ".")]


def in_unit(text: str | float, kind: str, option: str, *, unit: str, positive: bool = False) -> float:
    """One option value of ``kind`` in the option's stated ``unit``: ``"100"`` is 100 (exactly), ``"0.1 m/s"``
    is 100 for a unit of mm/s. ``positive``: must be > 0. Refuses infinities, NaN and units of another kind."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        raw = str(text).strip()
        try:
            if _BARE.match(raw):
                value = float(raw)
            else:
                from rx90.config import parse_quantity

                value = parse_quantity(raw, kind) / _unit_factor(kind, unit)
        except ValueError as exc:
            from rx90.config import KINDS

            # the config's wording says a bare number is SI; for an option it is in the option's unit
            reason = str(exc).replace(f"a bare number is {KINDS[kind].si})", f"a bare number is {unit})")
            raise Rx90Error(reason, field=option) from None
    if not math.isfinite(value):
        raise Rx90Error(f"expected a finite number, got {text!r}", field=option)
    if positive and value <= 0.0:
        raise Rx90Error(f"must be positive, got {text!r}", field=option)
    return value


def quantity(text: str | float, kind: str, option: str, *, unit: str, positive: bool = False) -> float:
    """One option value of ``kind`` in SI (:func:`in_unit` times the unit's factor)."""
    return in_unit(text, kind, option, unit=unit, positive=positive) * _unit_factor(kind, unit)


def quantity_list(text: str, kind: str, option: str, *, unit: str, positive: bool = True,
                  max_items: int = 10000) -> list[float]:
    """``"100,200,300"``, ``"100 mm/s,0.3 m/s"`` or ``"100:500:50"`` (stop included; ``"100:500:50 mm/s"``)
    -> the values in the option's ``unit`` (bare numbers exactly as written), in the order given; each
    positive unless ``positive=False``; no repeats."""
    raw = str(text).strip()
    if not raw:
        raise Rx90Error(f"expected V1,V2,... or START:STOP:STEP (in {unit}), got an empty value", field=option)
    if ":" in raw:
        shared = ""
        match = _TRAILING_UNIT.match(raw)
        if match and not _BARE.match(raw.split(":")[-1]):
            raw, shared = match.group(1), match.group(2)
        parts = raw.split(":")
        if len(parts) != 3 or "," in raw:
            raise Rx90Error(f"expected START:STOP:STEP (stop included), e.g. 100:500:50, got {text!r}", field=option)
        start, stop, step = (in_unit(f"{p.strip()} {shared}".strip(), kind, option, unit=unit) for p in parts)
        if step <= 0:
            raise Rx90Error(f"the step of {text!r} must be positive", field=option)
        if stop < start:
            raise Rx90Error(f"{text!r} is empty: STOP is below START", field=option)
        count = int(math.floor((stop - start) / step * (1 + 1e-12) + 1e-9)) + 1
        if count > max_items:
            raise Rx90Error(f"{text!r} gives {count} values, more than {max_items}; take a larger step", field=option)
        values = [round(start + k * step, 9) for k in range(count)]
    else:
        items = [p.strip() for p in raw.split(",")]
        if any(not p for p in items):
            raise Rx90Error(f"empty item in {text!r} (two commas, or a trailing comma?)", field=option)
        values = [in_unit(p, kind, option, unit=unit) for p in items]
    if positive and any(v <= 0 for v in values):
        raise Rx90Error(f"expected positive values, got {text!r}", field=option)
    seen = set()
    for v in values:
        key = round(v, 9)
        if key in seen:
            raise Rx90Error(f"{v:g} {unit} is given twice in {text!r}", field=option)
        seen.add(key)
    return values


def speed_mm_s(text: str | float | None, option: str = "--speed") -> float | None:
    """A path speed [mm/s] from ``"100"`` or ``"0.1 m/s"``; positive; None stays None."""
    return None if text is None else in_unit(text, "speed", option, unit="mm/s", positive=True)


def radius_mm(text: str | float | None, option: str = "--radius") -> float | None:
    """A corner radius [mm] from ``"25"`` or ``"0.025 m"``; positive; None stays None."""
    return None if text is None else in_unit(text, "length", option, unit="mm", positive=True)


def margin_mm(text: str | float | None, option: str = "--margin") -> float | None:
    """A path-error margin [mm] from ``"0.02"`` or ``"0.00002 m"``; >= 0; None stays None."""
    if text is None:
        return None
    value = in_unit(text, "length", option, unit="mm")
    if value < 0.0:
        raise Rx90Error(f"must be >= 0, got {text!r}", field=option)
    return value


def fraction(text: str | float | None, option: str) -> float | None:
    """A dimensionless number from ``"0.05"`` or ``"5 %"`` (a per cent sign divides by 100); finite; None stays None."""
    if text is None:
        return None
    raw = str(text).strip()
    scale = 1.0
    if raw.endswith("%"):
        raw, scale = raw[:-1].strip(), 0.01
    if not _BARE.match(raw):
        raise Rx90Error(f"expected a number such as 0.05 or 5 %, got {text!r}", field=option)
    value = float(raw) * scale
    if not math.isfinite(value):
        raise Rx90Error(f"expected a finite number, got {text!r}", field=option)
    return value


def frequency(text: str | float | None, option: str) -> float | None:
    """A frequency [Hz] from ``"5"`` or ``"5 Hz"``, ``"0.5 kHz"``; positive; None stays None."""
    return None if text is None else quantity(text, "frequency", option, unit="Hz", positive=True)


def duration(text: str | float | None, option: str) -> float | None:
    """A duration [s] from ``"0.25"`` (s) or ``"250 ms"``; positive; None stays None."""
    return None if text is None else quantity(text, "time", option, unit="s", positive=True)


def window(text: str, option: str = "--window") -> tuple[float, float]:
    """``START:END`` in seconds (``12.5:40``, ``20 s:50 s``, ``500 ms:2 s``) -> (start, end) [s], 0 <= start < end."""
    parts = str(text).split(":")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise Rx90Error(f"expected START:END in seconds, e.g. 12.5:40 or '20 s:50 s', got {text!r}", field=option)
    try:
        start, end = (quantity(p, "time", option, unit="s") for p in parts)
    except Rx90Error as exc:
        raise Rx90Error(f"expected START:END in seconds, e.g. 12.5:40 or '20 s:50 s', got {text!r} ({exc.message})",
                        field=option) from None
    if start < 0 or end <= start:
        raise Rx90Error(f"a window needs 0 <= START < END, got {text!r}", field=option)
    return start, end


def windows(texts: Sequence[str], option: str = "--window") -> list[tuple[float, float]]:
    """Repeated ``--window`` options -> [(start, end)] [s]; overlapping windows are refused (their samples
    would count twice)."""
    spans = [window(t, option) for t in texts]
    ordered = sorted(zip(spans, texts))
    for (first, a), (second, b) in zip(ordered, ordered[1:]):
        if second[0] < first[1]:
            raise Rx90Error(f"windows {a} and {b} overlap: their samples would count twice; give disjoint windows",
                            field=option)
    return spans


def number_list(text: str | None, option: str, *, integer: bool = False) -> list[float] | None:
    """``"1,2,3"`` -> [1.0, 2.0, 3.0] (unit-free numbers, comma-separated, positive); ``integer``: whole numbers."""
    if text is None:
        return None
    items = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in items if p]
    except ValueError:
        raise Rx90Error(f"expected comma-separated numbers, got {text!r}", field=option) from None
    if not values or len(values) != len(items) or any(not math.isfinite(v) or v <= 0 for v in values):
        raise Rx90Error(f"expected positive numbers separated by commas, got {text!r}", field=option)
    if integer and any(v != int(v) for v in values):
        raise Rx90Error(f"expected whole numbers, got {text!r}", field=option)
    return values


def vector3(text: str | None, option: str) -> list[float] | None:
    """``"0,0.03,0.11"`` -> [0.0, 0.03, 0.11]: three finite numbers, comma-separated (signed)."""
    if text is None:
        return None
    items = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in items]
    except ValueError:
        raise Rx90Error(f"expected three comma-separated numbers x,y,z, got {text!r}", field=option) from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise Rx90Error(f"expected three finite numbers x,y,z, got {text!r}", field=option)
    return values


def path_list(value: str) -> list[Path]:
    """``configs/seams/line.yaml,corner_fixed.yaml`` -> the comma-separated paths; a bare file name after
    the first that does not exist here but beside the first file is taken from the first file's folder."""
    items = [v.strip() for v in str(value).split(",") if v.strip()]
    paths = [Path(v) for v in items]
    if not paths:
        return paths
    folder = paths[0].parent
    return [paths[0]] + [folder / p if not p.exists() and p.parent == Path(".") and (folder / p).exists() else p
                         for p in paths[1:]]


# --------------------------------------------------------------------------------------------
# deprecated spellings (kept for one release)
# --------------------------------------------------------------------------------------------


#: command name -> {old spelling: (new spelling, how the old value becomes the new option's values)}
DEPRECATED: dict[str, dict[str, tuple[str, Callable[[str], list[str]] | None]]] = {
    "validate": {"--lowpass": ("--cutoff", None)},
    "fit-tracking": {"--window": ("--reversal-window", None)},
}


def rewrite_deprecated(command: str | None, args: list[str], warn: Callable[[str], None] | None = None) -> list[str]:
    """``args`` with every old spelling of ``command``'s options (:data:`DEPRECATED`) replaced by the new
    one, one warning line per old spelling used (on stderr unless ``warn`` is given)."""
    table = DEPRECATED.get(command or "")
    if not table:
        return list(args)
    warn = warn or (lambda line: sys.stderr.write(line + "\n"))
    out: list[str] = []
    items = list(args)
    k = 0
    warned: set[str] = set()
    while k < len(items):
        arg = items[k]
        if arg == "--":
            out.extend(items[k:])
            break
        name, eq, inline = arg.partition("=")
        if name in table:
            new, transform = table[name]
            if name not in warned:
                warn(f"warning: {command} {name} is deprecated, say {new} (the old spelling goes in the next release)")
                warned.add(name)
            if eq:
                value = inline
            elif k + 1 < len(items):
                k += 1
                value = items[k]
            else:
                out.append(new)  # no value: the parser says so for the new name
                break
            for v in (transform(value) if transform else [value]):
                out.extend([new, v])
        else:
            out.append(arg)
        k += 1
    return out
