"""The exchange format: CSV (with ``# key: value`` metadata lines), ``.npz`` and MATLAB ``.mat`` in;
CSV and ``.npz`` out. Loading yields one validated :class:`~pilotsim.records.DataRecord`.

CSV metadata values are JSON where they parse as JSON (numbers, objects), text otherwise.
Writes go to a temporary file that is renamed into place, so a failed write leaves nothing behind.
"""

from __future__ import annotations

import io as _io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from pilotsim.errors import PilotsimError
from pilotsim.records import SIGNALS, DataRecord


def _record(path: Path, columns: dict[str, np.ndarray], metadata: dict[str, Any]) -> DataRecord:
    if "t" not in columns:
        raise PilotsimError(f"{path}: missing column 't'")
    known = {k: v for k, v in columns.items() if k in SIGNALS}
    extra = {k: v for k, v in columns.items() if k not in SIGNALS}
    try:
        return DataRecord(**known, extra=extra, metadata=metadata)
    except ValidationError as exc:
        raise PilotsimError(f"{path}: " + "; ".join(e["msg"].removeprefix("Value error, ")
                                                    for e in exc.errors())) from None


def _parse_meta_value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def read_csv(path: Path) -> DataRecord:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise PilotsimError(f"{path}: unreadable file ({exc.__class__.__name__})") from None
    metadata: dict[str, Any] = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines) and (lines[i].startswith("#") or not lines[i].strip()):
        body = lines[i].lstrip("#").strip()
        if ":" in body:
            key, value = body.split(":", 1)
            metadata[key.strip()] = _parse_meta_value(value.strip())
        i += 1
    if i >= len(lines):
        raise PilotsimError(f"{path}: no header row")
    header = [h.strip() for h in lines[i].split(",")]
    if len(set(header)) != len(header):
        raise PilotsimError(f"{path}: repeated column names in the header")
    body = [ln for ln in lines[i + 1:] if ln.strip()]
    if not body:
        raise PilotsimError(f"{path}: no data rows")
    try:
        data = np.loadtxt(_io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise PilotsimError(f"{path}: a data row is not {len(header)} numbers ({str(exc).splitlines()[0]})") from None
    if data.shape[1] != len(header):
        raise PilotsimError(f"{path}: {data.shape[1]} values per row but {len(header)} columns in the header")
    return _record(path, {h: data[:, j] for j, h in enumerate(header)}, metadata)


def read_npz(path: Path) -> DataRecord:
    try:
        with np.load(path, allow_pickle=False) as z:
            columns = {k: np.asarray(z[k], float).ravel() for k in z.files if k != "metadata"}
            metadata = json.loads(str(z["metadata"])) if "metadata" in z.files else {}
    except (OSError, ValueError) as exc:
        raise PilotsimError(f"{path}: unreadable file ({exc})") from None
    return _record(path, columns, metadata)


def _mat_struct_fields(value: Any) -> dict[str, Any]:
    if isinstance(value, np.ndarray) and value.dtype.names:
        item = value.ravel()[0]
        return {name: item[name] for name in value.dtype.names}
    return {}


def read_mat(path: Path, group: str | None = None) -> DataRecord:
    import scipy.io

    try:
        mat = scipy.io.loadmat(path)
    except Exception as exc:  # scipy raises several types for a bad file
        raise PilotsimError(f"{path}: unreadable file ({exc.__class__.__name__}: {exc})") from None
    top = {k: v for k, v in mat.items() if not k.startswith("__")}
    if group is not None:
        fields = _mat_struct_fields(top.get(group))
        if not fields:
            structs = [k for k, v in top.items() if _mat_struct_fields(v)]
            raise PilotsimError(f"{path}: no struct named {group!r} (structs: {', '.join(structs) or 'none'})")
        top.update(fields)
    columns: dict[str, np.ndarray] = {}
    for k, v in top.items():
        if k in SIGNALS and isinstance(v, np.ndarray) and v.dtype.kind in "fiu":
            columns[k] = np.asarray(v, float).ravel()
    metadata: dict[str, Any] = {"source": str(path)}
    if group:
        metadata["group"] = group
    for key in ("display", "motion"):  # the experiment (pilotsim.records.Experiment), where stated
        v = top.get(key)
        if isinstance(v, np.ndarray) and v.size:
            item = v.ravel()[0] if v.dtype.kind != "U" else "".join(v.ravel().tolist())
            metadata[key] = item.item() if isinstance(item, np.generic) else item
    return _record(path, columns, metadata)


def read_record(path: str | os.PathLike, group: str | None = None) -> DataRecord:
    """Load a data file in the exchange format (``.csv``, ``.npz``, ``.mat``)."""
    p = Path(path)
    if not p.exists():
        raise PilotsimError(f"{p}: no such file")
    if p.is_dir():
        raise PilotsimError(f"{p}: is a folder, not a data file")
    suffix = p.suffix.lower()
    if group is not None and suffix != ".mat":
        raise PilotsimError(f"{p}: --group applies to .mat files only")
    if suffix == ".csv":
        return read_csv(p)
    if suffix == ".npz":
        return read_npz(p)
    if suffix == ".mat":
        return read_mat(p, group)
    raise PilotsimError(f"{p}: unknown file type {suffix or '(none)'!r} (use .csv, .npz or .mat)")


def _meta_text(value: Any) -> str:
    if isinstance(value, str) and "\n" not in value:
        try:
            json.loads(value)
        except ValueError:
            return value  # plain text that would not be mistaken for JSON
    return json.dumps(value, separators=(",", ":"))


def atomic_write(path: Path, write) -> None:
    """Call ``write(file_object)`` on a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise PilotsimError(f"{path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_record(record: DataRecord, path: str | os.PathLike) -> Path:
    """Write ``record`` as ``.csv`` or ``.npz`` (by the file name's ending)."""
    p = Path(path)
    suffix = p.suffix.lower()
    cols = record.columns()
    if suffix == ".csv":
        def write(fh):
            head = "".join(f"# {k}: {_meta_text(v)}\n" for k, v in record.metadata.items())
            fh.write(head.encode())
            fh.write((",".join(cols) + "\n").encode())
            np.savetxt(fh, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g")
    elif suffix == ".npz":
        def write(fh):
            np.savez_compressed(fh, metadata=np.array(json.dumps(record.metadata)), **cols)
    else:
        raise PilotsimError(f"{p}: cannot write {suffix or 'files without an ending'!r} (use .csv or .npz)")
    atomic_write(p, write)
    return p
