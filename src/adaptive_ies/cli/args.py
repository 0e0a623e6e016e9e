"""The one validation layer of the command line: a type for every flag.

Every flag of every sub-command takes one of the types below (argparse's ``type=``), so a bad
value is refused while the arguments are parsed, before any work: one line on stderr, exit
status 2, nothing written. Each type knows the values it refuses (:meth:`Arg.bad_values`), which
the test suite's hostile sweep feeds to every flag (``tests/test_hostile_cli.py``).

The bounds guard resources as well as meaning: a count that would not fit in memory, or would
run for hours, is refused with the largest value the command takes.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

__all__ = ["Arg", "address", "choice_text", "floats", "input_file", "integer", "name", "output_dir",
           "output_file", "real", "refuse_given", "seed", "MAX_TEXT"]

#: Longest free text (a column, preset or model name) a flag takes [characters].
MAX_TEXT = 200


@dataclass(frozen=True)
class Arg:
    """An argparse ``type=``: converts the flag's text or raises with what to pass instead.

    Parameters
    ----------
    convert : callable
        ``text -> value``; raises :class:`ValueError` with the reason.
    describe : str
        What the flag takes, as the error message says it ("an integer from 1 to 1000").
    bad : tuple of str
        Values this type refuses, for the hostile sweep.
    """

    convert: Callable[[str], Any]
    describe: str
    bad: tuple[str, ...] = field(default=())

    def __call__(self, text: str) -> Any:
        try:
            return self.convert(text)
        except (ValueError, OverflowError) as exc:
            reason = f" ({exc})" if str(exc) else ""
            raise argparse.ArgumentTypeError(f"expected {self.describe}, got {_show(text)}{reason}") from None

    def bad_values(self) -> tuple[str, ...]:
        """Values this type refuses (for tests)."""
        return self.bad


def _show(text: str) -> str:
    return repr(text if len(text) <= 300 else text[:297] + "...")


def _number_bounds(minimum: float | None, maximum: float | None, strict_min: bool, strict_max: bool) -> str:
    lo = "" if minimum is None else f"{'above' if strict_min else 'at least'} {minimum:g}"
    hi = "" if maximum is None else f"{'below' if strict_max else 'at most'} {maximum:g}"
    return " and ".join(s for s in (lo, hi) if s)


def integer(minimum: int | None = None, maximum: int | None = None) -> Arg:
    """A whole number within ``[minimum, maximum]`` (either may be open)."""

    def convert(text: str) -> int:
        value = int(text.strip().replace("_", ""), 10)
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise ValueError("")
        return value

    if minimum is not None and maximum is not None:
        bounds = f"from {minimum:,} to {maximum:,}"
    elif minimum is not None:
        bounds = f"of at least {minimum:,}"
    else:
        bounds = "" if maximum is None else f"of at most {maximum:,}"
    bad = ["", " ", "abc", "1.5", "1e3", "0x10", "nan", "9" * 30]
    if minimum is not None:
        bad.append(str(minimum - 1))
    if maximum is not None:
        bad.append(str(maximum + 1))
    return Arg(convert, "an integer" + (f" {bounds}" if bounds else ""), tuple(bad))


def seed() -> Arg:
    """A random seed: numpy's ``SeedSequence`` takes the integers from 0 to 2**63 - 1 here."""
    return integer(0, 2**63 - 1)


def real(minimum: float | None = None, maximum: float | None = None, *, strict_min: bool = False,
         strict_max: bool = False) -> Arg:
    """A finite number within the bounds (``strict_*``: the bound itself is refused)."""

    def convert(text: str) -> float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError("not finite")
        if minimum is not None and (value < minimum or (strict_min and value == minimum)):
            raise ValueError("")
        if maximum is not None and (value > maximum or (strict_max and value == maximum)):
            raise ValueError("")
        return value

    bounds = _number_bounds(minimum, maximum, strict_min, strict_max)
    bad = ["", " ", "abc", "1,5", "nan", "inf", "-inf", "1e999", "-1e999"]
    if minimum is not None:
        bad.append(repr(minimum) if strict_min else repr(minimum - 1.0 - abs(minimum)))
    if maximum is not None:
        bad.append(repr(maximum) if strict_max else repr(maximum + 1.0 + abs(maximum)))
    return Arg(convert, "a finite number" + (f" {bounds}" if bounds else ""), tuple(bad))


def floats(minimum: float | None = None, *, strict_min: bool = False, max_count: int = 1000) -> Arg:
    """A comma-separated, non-empty list of finite numbers, each within the bound; a tuple."""
    one = real(minimum, strict_min=strict_min)

    def convert(text: str) -> tuple[float, ...]:
        parts = [p.strip() for p in text.split(",")]
        if not text.strip() or any(not p for p in parts):
            raise ValueError("empty entry")
        if len(parts) > max_count:
            raise ValueError(f"more than {max_count} values")
        return tuple(one.convert(p) for p in parts)

    bounds = _number_bounds(minimum, None, strict_min, False)
    return Arg(convert, "comma-separated finite numbers" + (f" {bounds}" if bounds else ""),
               ("", ",", "1,,2", "1,abc", "nan", "1,inf") + tuple(b for b in one.bad if b not in ("", "abc", "nan", "1,5")))


def name(max_len: int = MAX_TEXT, pattern: str = r"[^\x00-\x1f]+") -> Arg:
    """Free text: not empty, at most ``max_len`` characters, no control characters."""

    def convert(text: str) -> str:
        if not text.strip():
            raise ValueError("empty")
        if len(text) > max_len:
            raise ValueError(f"longer than {max_len} characters")
        if not re.fullmatch(pattern, text):
            raise ValueError("control characters")
        return text

    return Arg(convert, f"a name of 1 to {max_len} characters", ("", "   ", "x" * (max_len + 1), "a\nb"))


def choice_text(options: tuple[str, ...], *, files: bool = False) -> Arg:
    """One of ``options``, or (``files``) the path of an existing file."""

    def convert(text: str) -> str:
        if text in options:
            return text
        if files and text and Path(text).is_file():
            return text
        raise ValueError(f"use {', '.join(options)}" + (" or an existing file" if files else ""))

    return Arg(convert, " or ".join(options) + (" or the path of a file" if files else ""),
               ("", "nope", "no-such-file.json" if files else "NOPE"))


def input_file(*, suffixes: tuple[str, ...] = ()) -> Arg:
    """The path of an existing, readable file (with one of ``suffixes`` when given)."""

    def convert(text: str) -> str:
        if not text.strip():
            raise ValueError("empty path")
        p = Path(text)
        if not p.exists():
            raise ValueError("no such file")
        if not p.is_file():
            raise ValueError("not a file")
        if not os.access(p, os.R_OK):
            raise ValueError("not readable")
        if suffixes and p.suffix.lower() not in suffixes:
            raise ValueError(f"expected a {' or '.join(suffixes)} file")
        return text

    what = f"an existing {'/'.join(s.lstrip('.').upper() for s in suffixes)} file" if suffixes else "an existing file"
    return Arg(convert, what, ("", "no-such-file" + (suffixes[0] if suffixes else ".csv"), "."))


def output_dir() -> Arg:
    """A folder to write into: not empty, not an existing file; made when the command succeeds."""

    def convert(text: str) -> str:
        if not text.strip():
            raise ValueError("empty path; name a folder, e.g. --out out/run1")
        p = Path(text)
        if p.exists() and not p.is_dir():
            raise ValueError("an existing file, not a folder")
        if len(text) > 4096:
            raise ValueError("path too long")
        return text

    return Arg(convert, "an output folder", ("", " "))


def output_file() -> Arg:
    """A file to write: not empty, not an existing folder."""

    def convert(text: str) -> str:
        if not text.strip():
            raise ValueError("empty path")
        p = Path(text)
        if p.is_dir() or text.endswith(("/", os.sep)):
            raise ValueError("a folder, not a file")
        return text

    return Arg(convert, "an output file", ("", " ", "."))


def address() -> Arg:
    """A Dask scheduler's address, ``tcp://HOST:PORT`` (or ``HOST:PORT``), port 1-65535."""

    def convert(text: str) -> str:
        m = re.fullmatch(r"(?:(tcp|tls|inproc|ucx|ws|wss)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})", text.strip())
        if not m or not 1 <= int(m[3]) <= 65535:
            raise ValueError("use tcp://HOST:PORT")
        return text.strip()

    return Arg(convert, "a scheduler address tcp://HOST:PORT", ("", "notanaddress", "tcp://host", "tcp://host:0",
                                                               "tcp://host:99999", "host:port"))


def refuse_given(namespace: argparse.Namespace, flags: tuple[str, ...], because: str) -> None:
    """Refuse flags that do not apply here (they were given, i.e. are not ``None``).

    Raises
    ------
    ValidationError
        Naming each such flag and why it does not apply.
    """
    from ..exceptions import ValidationError

    given = ["--" + f.replace("_", "-") for f in flags if getattr(namespace, f, None) is not None]
    if given:
        raise ValidationError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply here: {because}; "
                              "drop the flag")
