"""The small files a run reads back (JSON, YAML, CSV): written atomically, read with one-line errors.

A crash, a kill or a full disk while writing leaves the previous version of a file (or none),
never a truncated one: `write_text` writes a temporary file beside the target, flushes and
fsyncs it, then renames it over the target (a rename is atomic on POSIX file systems). A file
that is truncated or malformed anyway (written by hand, or by an older version) is reported by
`read_json` / `read_yaml` as a `RunFileError` naming the file, not as a parser traceback.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import yaml


class RunFileError(ValueError):
    """A run file is missing, truncated or malformed, or cannot be written; the message names it."""


def write_text(path, text: str) -> None:
    """Atomically replace `path` with `text` (see the module docstring)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise RunFileError(f"{path}: cannot write ({e.strerror or e})") from None


def strict_json(obj) -> str:
    """JSON with NaN and inf as null (strict JSON readers reject them)."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(obj), indent=1)


def write_json(path, obj) -> None:
    write_text(path, strict_json(obj))


def _read(path, parse, errors: tuple, what: str, describe) -> Any:
    """parse(text of path), with a missing or unparsable file as one RunFileError naming it."""
    path = Path(path)
    try:
        return parse(path.read_text())
    except FileNotFoundError:
        raise RunFileError(f"{path}: not found") from None
    except errors + (UnicodeDecodeError,) as e:
        raise RunFileError(f"{path}: not valid {what}: {describe(e)}") from None


def read_json(path) -> Any:
    return _read(path, json.loads, (json.JSONDecodeError,), "JSON (truncated or edited?)", str)


def read_yaml(path) -> Any:
    return _read(path, yaml.safe_load, (yaml.YAMLError,), "YAML", yaml_problem)


def yaml_problem(e: Exception) -> str:
    """One line out of a (multi-line) YAML error: the problem and where it is."""
    problem = getattr(e, "problem", None) or str(e).strip().splitlines()[0]
    mark = getattr(e, "problem_mark", None)
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else problem
