"""One reader for every file wmrsab writes and later reads back: run folders (`Result.load`,
`wmrsab plot`), a tune's tune.json and journal, a sweep's sweep.json and parts, an export's
wmrsab-export.json. Each file's shape is a JSON Schema declared beside its writer; a file that is
missing, unreadable or not of its shape is one line naming the file, the field and what is wrong
(DamagedFile, exit 2), never a traceback and never a silent partial answer.

jsonschema does the checking: a schema is data a reader can see, and its errors carry the path of
the field that failed.
"""

from __future__ import annotations

import csv
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import DamagedFile

NUMBER_OR_NULL = {"type": ["number", "null"]}  # indices.json writes a NaN index as null (strict JSON)


@dataclass(frozen=True)
class Shape:
    """What a file must look like: its JSON Schema and what to do when it does not."""

    schema: dict[str, Any]
    remedy: str  # said after the cause, e.g. "export the folder again"


def _first_error(schema: dict[str, Any], value: Any) -> str | None:
    from jsonschema import Draft202012Validator
    from jsonschema.exceptions import best_match

    err = best_match(Draft202012Validator(schema).iter_errors(value))
    if err is None:
        return None
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err.absolute_path).lstrip(".")
    return f"{where or 'the file'}: {_reason(err)}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _reason(err: Any) -> str:
    """jsonschema's message without the whole offending value (which may be a long object)."""
    kind, want = err.validator, err.validator_value
    if kind == "type":
        names = want if isinstance(want, list) else [want]
        return f"must be {' or '.join(names)}, got {_short(err.instance)}"
    if kind == "const":
        return f"must be {want!r}, got {_short(err.instance)}"
    if kind == "enum":
        return f"must be one of {', '.join(map(str, want))}, got {_short(err.instance)}"
    if kind == "required":
        return err.message.replace(" is a required property", " is missing")
    bound = {"minimum": "at least", "maximum": "at most", "exclusiveMinimum": "above", "exclusiveMaximum": "below"}
    if kind in bound:
        return f"must be {bound[kind]} {want}, got {_short(err.instance)}"
    if kind in ("minItems", "maxItems"):
        return f"must hold {'at least' if kind == 'minItems' else 'at most'} {want} items, got {len(err.instance)}"
    return err.message if len(err.message) <= 120 else err.message[:117] + "..."


def refuse(path: Path, why: str, remedy: str = "") -> DamagedFile:
    """The one line for a file that is not what its writer wrote."""
    why = " ".join(why.split())  # one line, whatever a library's message holds
    return DamagedFile(f"{path}: damaged, {why}" + (f"; {remedy}" if remedy else ""))


def _missing(path: Path, remedy: str = "") -> DamagedFile:
    return DamagedFile(f"{path}: missing" + (f"; {remedy}" if remedy else ""))


def read_text(path: Path, remedy: str = "") -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise _missing(path, remedy) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise refuse(path, f"unreadable ({exc})", remedy) from None


def check(path: Path, value: Any, shape: Shape) -> Any:
    """value (read from path) if it has the shape, else one line naming the field."""
    bad = _first_error(shape.schema, value)
    if bad:
        raise refuse(path, bad, shape.remedy)
    return value


def read_json(path: Path, shape: Shape) -> Any:
    """A JSON file of the shape: its value."""
    text = read_text(path, shape.remedy)
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise refuse(path, f"not JSON ({exc})", shape.remedy) from None
    return check(path, value, shape)


def read_json_lines(path: Path, shape: Shape) -> list[Any]:
    """A file of one JSON value per line (a journal), each of the shape: the first that is not is
    named by its line number."""
    try:
        lines = path.read_bytes().splitlines()
    except OSError as exc:
        raise refuse(path, f"unreadable ({exc})", shape.remedy) from None
    values = []
    for n, line in enumerate(lines, 1):
        try:
            value = json.loads(line)
        except ValueError:
            raise refuse(path, f"line {n} is not JSON", shape.remedy) from None
        bad = _first_error(shape.schema, value)
        if bad:
            raise refuse(path, f"line {n}, {bad}", shape.remedy)
        values.append(value)
    return values


def _ends_a_line(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(0, 2)
        if fh.tell() == 0:
            return True
        fh.seek(-1, 2)
        return fh.read(1) == b"\n"


def read_series(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A series.csv: a header of names (t first, each once) and finite-or-NaN rows of as many
    numbers, t finite and increasing from row to row; its t and its other columns by name."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh))
        if not _ends_a_line(path):
            raise refuse(path, "its last line is cut short (no line end)")
        with warnings.catch_warnings():  # a header alone: "input contained no data", said below
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except FileNotFoundError:
        raise _missing(path) from None
    except (OSError, StopIteration, ValueError, UnicodeDecodeError) as exc:
        raise refuse(path, f"unreadable as a series file ({exc or 'empty'})") from None
    if not header or header[0] != "t" or len(set(header)) != len(header):
        raise refuse(path, "the header must name t first and each column once")
    if data.shape[0] == 0:
        raise refuse(path, "a header and no rows")
    if data.shape[1] != len(header):
        raise refuse(path, f"the header names {len(header)} columns, the rows have {data.shape[1]}")
    t = data[:, 0]
    if not np.all(np.isfinite(t)):
        raise refuse(path, f"t is not finite in row {int(np.argmin(np.isfinite(t))) + 2}")
    back = np.diff(t) <= 0
    if back.any():
        raise refuse(path, f"t does not increase at row {int(np.argmax(back)) + 3} (rows appended?)")
    return t, {name: data[:, k] for k, name in enumerate(header) if k}


def read_parquet(
    path: Path, key: bytes, digest: str, remedy: str, columns: list[str] | None = None, required: tuple[str, ...] = ()
):
    """A Parquet file written with `key: digest` in its metadata (whose rows these are), as a pyarrow
    table (of columns, when given); one line when it is damaged, another's, or lacks a column it is
    read for or must hold (required)."""
    import pyarrow.parquet as pq

    try:
        info = pq.read_metadata(path)
        meta, names = info.metadata or {}, info.schema.to_arrow_schema().names
    except (OSError, ValueError) as exc:  # pyarrow raises ArrowInvalid (a ValueError) for a truncated file
        raise refuse(path, str(exc), remedy) from None
    if meta.get(key, b"").decode(errors="replace") != digest:
        raise DamagedFile(f"{path}: rows of another spec (or of an older wmrsab); {remedy}")
    missing = [c for c in dict.fromkeys([*(columns or ()), *required]) if c not in names]
    if missing:
        raise refuse(path, f"no column {', '.join(missing)}", remedy)
    try:
        return pq.read_table(path, columns=columns)
    except (OSError, ValueError, KeyError) as exc:
        raise refuse(path, str(exc), remedy) from None
