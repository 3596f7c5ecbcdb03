"""Camera calibration files: OpenCV FileStorage YAML with the keys of OpenCV's own calibration sample.

Written and read keys: ``image_width``, ``image_height`` (pixels), ``camera_matrix`` (3×3, pixels) and
``distortion_coefficients`` (1×5 (k1, k2, p1, p2, k3) when we write; any 1×N or N×1 with N in 4, 5, 8, 12, 14
is accepted on reading, as OpenCV's sample writes 5×1). Extra keys (``avg_reprojection_error``, ``nframes``, …)
are ignored on reading. Every problem raises :class:`CalibrationFileError` naming the file and the field.

Files are written by OpenCV (``cv2.FileStorage``) and read by this module (YAML as OpenCV writes it, XML, JSON):
OpenCV 5.1's reader loops forever on some malformed files and corrupts memory on others (bench/fuzz.py).
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.errors import CalibrationFileError

FloatArray = NDArray[np.float64]

_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Intrinsics of one camera: image size (px), K (3×3, px) and OpenCV distortion coefficients (1×N)."""

    image_width: int
    image_height: int
    camera_matrix: FloatArray
    dist_coeffs: FloatArray

    def __post_init__(self) -> None:
        problems = _problems(self.image_width, self.image_height, self.camera_matrix, self.dist_coeffs)
        if problems:
            field, msg = problems[0]
            raise CalibrationFileError(f"CameraCalibration.{field}: {msg}")
        k = np.array(self.camera_matrix, dtype=float).reshape(3, 3)
        d = np.array(self.dist_coeffs, dtype=float).reshape(1, -1)
        k.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "image_width", int(self.image_width))
        object.__setattr__(self, "image_height", int(self.image_height))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.image_width, self.image_height

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])


def _problems(width: object, height: object, k: ArrayLike, d: ArrayLike) -> list[tuple[str, str]]:
    """List (field, message) of everything wrong with these values (empty when valid)."""
    out: list[tuple[str, str]] = []
    for name, v in (("image_width", width), ("image_height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            out.append((name, f"must be a positive integer number of pixels, got {v!r}"))
        elif not math.isfinite(float(v)) or float(v) != int(v) or int(v) <= 0:
            out.append((name, f"must be a positive integer number of pixels, got {v!r}"))
    try:
        ka = np.asarray(k, dtype=float)
    except (TypeError, ValueError):
        return [*out, ("camera_matrix", f"must be a 3×3 matrix of numbers, got {k!r}")]
    if ka.shape != (3, 3):
        out.append(("camera_matrix", f"must be 3×3, got shape {ka.shape}"))
    elif not np.isfinite(ka).all():
        out.append(("camera_matrix", f"has non-finite entries: {ka.tolist()}"))
    elif ka[0, 0] <= 0 or ka[1, 1] <= 0:
        out.append(("camera_matrix", f"focal lengths fx, fy must be > 0 px, got {ka[0, 0]}, {ka[1, 1]}"))
    elif ka[1, 0] != 0 or ka[2, 0] != 0 or ka[2, 1] != 0 or ka[2, 2] != 1:
        out.append(("camera_matrix", f"must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {ka.tolist()}"))
    try:
        da = np.asarray(d, dtype=float)
    except (TypeError, ValueError):
        return [*out, ("distortion_coefficients", f"must be a vector of numbers, got {d!r}")]
    if da.ndim != 2 or min(da.shape) != 1 or da.size not in _DIST_LENGTHS:
        out.append(("distortion_coefficients", f"must be 1×N or N×1 with N in {_DIST_LENGTHS}, got shape {da.shape}"))
    elif not np.isfinite(da).all():
        out.append(("distortion_coefficients", f"has non-finite entries: {da.ravel().tolist()}"))
    return out


MAX_FILE_BYTES = 1 << 20
"""A calibration file is a few kB: a larger one is refused unread."""
MAX_DIMENSION = 1 << 20
"""Largest image side, matrix rows or columns accepted (pixels, entries)."""


@dataclass(frozen=True)
class _Matrix:
    """An ``!!opencv-matrix`` as written: its header values (None when absent) and its data items."""

    rows: object
    cols: object
    dt: object
    data: list[object] | None


class _Other:
    """A value that is neither a number, a string nor an opencv-matrix (a sequence, a map, a null)."""


_Value = int | float | str | _Matrix | _Other


class _FileSyntaxError(Exception):
    """Raised inside the readers; the caller adds the file and (unless ``line`` is given) the line."""

    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.line = line


def _not_readable(path: Path, why: object) -> CalibrationFileError:
    return CalibrationFileError(f"{path}: not a readable OpenCV FileStorage file: {why}")


def _read_fields(path: Path) -> dict[str, _Value]:
    """The top-level fields of an OpenCV FileStorage file (YAML, XML or JSON, told apart by the first character).

    Read by this module, not by OpenCV: OpenCV 5.1's FileStorage parser loops forever on some malformed YAML and
    writes out of bounds on some malformed matrix headers (both found by bench/fuzz.py). The YAML read is the
    form OpenCV writes: ``name: value`` lines from the first column (after ``%YAML`` and ``---``), an
    ``!!opencv-matrix`` as indented ``rows``, ``cols``, ``dt`` and a ``data: [ … ]`` flow sequence; any other
    nested value is kept as "not a number or matrix".
    """
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise _not_readable(path, f"{size} bytes, more than a calibration file's {MAX_FILE_BYTES}")
        raw = path.read_bytes()
    except OSError as e:
        raise _not_readable(path, e.strerror or e) from e
    head = raw.lstrip()[:1]
    if head == b"<":
        return _xml_fields(raw, path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise _not_readable(path, f"not UTF-8 text ({e})") from None
    if head == b"{":
        return _json_fields(text, path)
    return _yaml_fields(text, path)


_KEY = re.compile(r"([A-Za-z_][A-Za-z0-9_.-]*)[ \t]*:(?:[ \t]+(.*?))?[ \t]*")
_INT = re.compile(r"[-+]?[0-9]{1,18}")
_FLOAT = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")
_SPECIAL = {".nan": math.nan, ".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf}


def _scalar(text: str) -> int | float | str:
    """A YAML (or XML) scalar as OpenCV writes it: a quoted string, an integer, a real (``.Nan``, ``.Inf``) or
    a plain string."""
    if text[:1] in ('"', "'"):
        quote = text[0]
        if len(text) < 2 or not text.endswith(quote):
            raise _FileSyntaxError(f"unterminated string {text[:40]!r}")
        body = text[1:-1]
        return body.replace('\\"', '"').replace("\\\\", "\\") if quote == '"' else body.replace("''", "'")
    text = text.split(" #", 1)[0].strip()
    if _INT.fullmatch(text):
        return int(text)
    if text.lower() in _SPECIAL:
        return _SPECIAL[text.lower()]
    if _FLOAT.fullmatch(text):
        return float(text)
    return text


def _flow_items(text: str) -> list[object]:
    """The items of a one-level flow sequence ``[ a, b, … ]`` (the whole of ``text``)."""
    text = text.strip()
    if not (text.startswith("[") and text.endswith("]")) or "[" in text[1:-1] or "]" in text[1:-1]:
        raise _FileSyntaxError("'data' must be a flow sequence [ number, number, ... ]")
    body = text[1:-1].strip()
    return [] if not body else [_scalar(item.strip()) for item in body.split(",")]


def _balanced(text: str) -> bool:
    depth = 0
    for ch in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(ch, 0)
        if depth < 0:
            return False
    return depth == 0


def _yaml_fields(text: str, path: Path) -> dict[str, _Value]:
    lines = text.splitlines()
    fields: dict[str, _Value] = {}
    i, started = 0, False
    while i < len(lines):
        line, number = lines[i], i + 1
        try:
            if not line.strip() or line.lstrip().startswith("#") or (not started and line.startswith("%")):
                i += 1
                continue
            started = True
            if line.rstrip() in ("---", "..."):
                i += 1
                continue
            if line[0] in " \t":
                raise _FileSyntaxError("an indented line outside any field")
            key = _KEY.fullmatch(line)
            if key is None:
                raise _FileSyntaxError("expected 'name: value'")
            name, value = key.group(1), key.group(2) or ""
            if name in fields:
                raise _FileSyntaxError(f"field '{name}' is given twice")
            j = i + 1
            while j < len(lines) and (not lines[j].strip() or lines[j][0] in " \t"):
                j += 1
            fields[name] = _yaml_value(value, lines[i + 1 : j], number)
            i = j
        except _FileSyntaxError as e:
            raise _not_readable(path, f"line {e.line or number}: {e}") from None
    return fields


def _yaml_value(value: str, block: list[str], number: int) -> _Value:
    """One field's value: the text after ``name:`` and the indented lines below it."""
    nested = [b.strip() for b in block if b.strip() and not b.strip().startswith("#")]
    if value == "!!opencv-matrix":
        return _yaml_matrix(block, number)
    if value[:1] in ("[", "{"):
        if not _balanced(" ".join([value, *nested])):
            raise _FileSyntaxError(f"unbalanced brackets in {value[:40]!r}")
        return _Other()
    if value.startswith("!!") or not value:
        return _Other()
    if nested:
        first = next(k for k, b in enumerate(block) if b.strip())
        raise _FileSyntaxError("a value continued on an indented line", number + 1 + first)
    return _scalar(value)


def _yaml_matrix(block: list[str], number: int) -> _Matrix:
    header: dict[str, object] = {}
    data: list[object] | None = None
    k = 0
    while k < len(block):
        line = block[k].strip()
        if not line or line.startswith("#"):
            k += 1
            continue
        key = _KEY.fullmatch(line)
        if key is None:
            raise _FileSyntaxError(f"line {number + 1 + k} of the matrix: expected 'rows', 'cols', 'dt' or 'data'")
        name, value = key.group(1), key.group(2) or ""
        if name in header or (name == "data" and data is not None):
            raise _FileSyntaxError(f"the matrix gives '{name}' twice")
        if name == "data":
            text = value
            while not _balanced(text) and k + 1 < len(block):
                k += 1
                text += " " + block[k].strip()
            data = _flow_items(text)
        else:
            header[name] = _scalar(value)
        k += 1
    return _Matrix(header.get("rows"), header.get("cols"), header.get("dt"), data)


def _xml_fields(raw: bytes, path: Path) -> dict[str, _Value]:
    from xml.etree import ElementTree  # expat: no external entities, bounded entity expansion

    try:
        root = ElementTree.fromstring(raw)
    except (ElementTree.ParseError, ValueError) as e:
        raise _not_readable(path, f"XML: {e}") from None
    if root.tag != "opencv_storage":
        raise _not_readable(path, f"XML whose root is <{root.tag}>, not <opencv_storage>")
    fields: dict[str, _Value] = {}
    for element in root:
        if element.tag in fields:
            raise _not_readable(path, f"XML: field '{element.tag}' is given twice")
        try:
            if element.get("type_id") == "opencv-matrix":
                parts = {c.tag: (c.text or "").strip() for c in element}
                rows, cols, dt = (_scalar(parts[n]) if n in parts else None for n in ("rows", "cols", "dt"))
                data: list[object] | None = None
                if "data" in parts:
                    data = [_scalar(x) for x in parts["data"].split()]
                fields[element.tag] = _Matrix(rows, cols, dt, data)
            elif len(element) or element.attrib:
                fields[element.tag] = _Other()
            else:
                fields[element.tag] = _scalar((element.text or "").strip())
        except _FileSyntaxError as e:
            raise _not_readable(path, f"XML field '{element.tag}': {e}") from None
    return fields


def _json_fields(text: str, path: Path) -> dict[str, _Value]:
    import json

    try:
        document = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise _not_readable(path, f"JSON: {type(e).__name__}: {e}") from None
    if not isinstance(document, dict):
        raise _not_readable(path, "JSON whose top level is not an object")
    fields: dict[str, _Value] = {}
    for name, value in document.items():
        if isinstance(value, dict) and value.get("type_id") == "opencv-matrix":
            data = value.get("data")
            fields[name] = _Matrix(value.get("rows"), value.get("cols"), value.get("dt"),
                                   data if isinstance(data, list) else None)
        elif isinstance(value, (int, float, str)) and not isinstance(value, bool):
            fields[name] = value
        else:
            fields[name] = _Other()
    return fields


def _read_int(fields: dict[str, _Value], path: Path, key: str) -> int:
    if key not in fields:
        raise CalibrationFileError(f"{path}: missing field '{key}'")
    value = fields[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CalibrationFileError(f"{path}: field '{key}' must be a number, got a non-numeric value")
    if not (math.isfinite(value) and value == int(value) and 0 < value <= MAX_DIMENSION):
        raise CalibrationFileError(f"{path}: field '{key}' must be a positive integer, got {value}")
    return int(value)


_ELEMENT_TYPE = re.compile(r"([1-9][0-9]{0,2})?[a-zA-Z]")
"""An !!opencv-matrix ``dt``: an optional channel count and one OpenCV type letter (``d``, ``3f``, ``u``...)."""


def _read_matrix(fields: dict[str, _Value], path: Path, key: str) -> FloatArray:
    if key not in fields:
        raise CalibrationFileError(f"{path}: missing field '{key}'")
    matrix = fields[key]
    if not isinstance(matrix, _Matrix):
        raise CalibrationFileError(f"{path}: field '{key}' must be an !!opencv-matrix (rows, cols, dt, data)")
    where = f"{path}: field '{key}' is not a valid !!opencv-matrix"
    dims = []
    for name, value in (("rows", matrix.rows), ("cols", matrix.cols)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= MAX_DIMENSION:
            raise CalibrationFileError(f"{where}: '{name}' must be a positive integer")
        dims.append(value)
    element = _ELEMENT_TYPE.fullmatch(matrix.dt) if isinstance(matrix.dt, str) else None
    if element is None:
        raise CalibrationFileError(f"{where}: 'dt' must be an OpenCV element type such as 'd'")
    channels = int(element.group(1) or 1)
    expected = dims[0] * dims[1] * channels
    if matrix.data is None or len(matrix.data) != expected:
        raise CalibrationFileError(f"{where}: 'data' must be a sequence of rows × cols × channels = {expected} numbers")
    values = []
    for item in matrix.data:
        try:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise TypeError
            values.append(float(item))
        except (TypeError, OverflowError):
            raise CalibrationFileError(f"{where}: 'data' must hold numbers, got {str(item)[:40]!r}") from None
    shape = (dims[0], dims[1]) if channels == 1 else (dims[0], dims[1], channels)
    return np.array(values, dtype=float).reshape(shape)


def load_camera_calibration(path: str | Path) -> CameraCalibration:
    """Read an OpenCV FileStorage YAML (or XML, JSON) calibration; raises CalibrationFileError naming file and
    field (see :func:`_read_fields` for what is read)."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationFileError(f"{p}: calibration file does not exist or is not a file")
    fields = _read_fields(p)
    width = _read_int(fields, p, "image_width")
    height = _read_int(fields, p, "image_height")
    k = _read_matrix(fields, p, "camera_matrix")
    d = _read_matrix(fields, p, "distortion_coefficients")
    problems = _problems(width, height, k, d)
    if problems:
        field, msg = problems[0]
        raise CalibrationFileError(f"{p}: field '{field}' {msg}")
    return CameraCalibration(width, height, k, d)


def save_camera_calibration(
    path: str | Path, calib: CameraCalibration, *, rms_px: float | None = None, n_frames: int | None = None,
    board: tuple[int, int] | None = None, square_m: float | None = None,
) -> None:
    """Write ``calib`` as OpenCV FileStorage YAML with the keys of OpenCV's calibration sample."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationFileError(f"{p}: cannot open for writing")
    try:
        fs.write("calibration_time", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"))
        if n_frames is not None:
            fs.write("nframes", int(n_frames))
        fs.write("image_width", int(calib.image_width))
        fs.write("image_height", int(calib.image_height))
        if board is not None:
            fs.write("board_width", int(board[0]))
            fs.write("board_height", int(board[1]))
        if square_m is not None:
            fs.write("square_size", float(square_m))
        fs.write("camera_matrix", np.asarray(calib.camera_matrix, dtype=np.float64))
        fs.write("distortion_coefficients", np.asarray(calib.dist_coeffs, dtype=np.float64).reshape(1, -1))
        if rms_px is not None:
            fs.write("avg_reprojection_error", float(rms_px))
    finally:
        fs.release()
