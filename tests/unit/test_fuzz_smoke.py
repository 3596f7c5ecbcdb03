"""The coverage-guided fuzz benchmark (bench/fuzz.py) in small, and the crashes it found, as regression tests.

* The smoke run (CI): every target of ``rhex-servo bench fuzz`` for :data:`SMOKE_RUNS` inputs under
  libFuzzer (atheris), each in its own process, must report 0 crashes and 0 hangs, with its seeds (real inputs)
  accepted and coverage measured. Skipped, with the reason, when atheris is not installed.
* The harness can fail: deliberately broken targets (an undocumented exception, a slow input, a process that
  dies on an input) are reported as a crash, a hang and a crash, and the exit code says so.
* Regression tests (no atheris needed): each input class the fuzzer found crashing a decoder now raises the
  decoder's documented error. The inputs are rebuilt from the product's own files, with the one change the
  fuzzer's input had (its saved input was a mutated seed of a few kB).
"""

from __future__ import annotations

import ctypes.util
import dataclasses
import importlib.util
import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bench import fuzz
from drivers import gait_protocol as gp
from runtime.commands.bench import TOPICS
from runtime.config import ConfigError, load_config
from vision.calibration_io import CameraCalibration, load_camera_calibration, save_camera_calibration
from vision.color_lut import BEACON_CLASSES, LEVELS, ColorTable, load_color_table, save_color_table
from vision.errors import CalibrationFileError, ColorTableError

SMOKE_RUNS = 300
REPO = Path(__file__).resolve().parents[2]
needs_atheris = pytest.mark.skipif(
    importlib.util.find_spec("atheris") is None,
    reason="atheris is not installed (pip install atheris; it is part of the dev extra): no fuzz smoke run",
)


# ---------------------------------------------------------------------------------------------------------
# the smoke run


@needs_atheris
@pytest.mark.parametrize("name", fuzz.DEFAULT_TARGETS)
def test_every_decoder_survives_a_short_coverage_guided_fuzz(name: str, tmp_path: Path) -> None:
    r = fuzz.run_target(name, SMOKE_RUNS, artifacts=tmp_path / "artifacts", workdir=tmp_path)
    problems = [*r.crashes, *r.deaths, *r.hangs]
    assert r.n_crashes == 0 and r.n_hangs == 0, json.dumps(problems, indent=1)[:4000]
    assert r.complete and r.inputs >= SMOKE_RUNS, (r.inputs, r.deaths)
    assert r.accepted + sum(r.rejections.values()) == r.inputs  # every input counted once
    assert r.cov is not None and r.cov > 0 and r.instrumented["functions"] > 0  # coverage really measured
    assert r.seeds > 0 and r.seed_outcomes and set(r.seed_outcomes.values()) == {"accepted"}, r.seed_outcomes


def test_the_benchmark_is_a_bench_topic() -> None:
    assert TOPICS["fuzz"] == "bench.fuzz"
    assert set(fuzz.DEFAULT_TARGETS) >= {f"msg-{t}" for t in fuzz.MESSAGE_TAGS} | {"msg-any"}
    assert {"can-decode", "can-dbc", "can-encode", "config-file", "colour-file", "calibration", "landmark-file",
            "mcap-file"} <= set(fuzz.DEFAULT_TARGETS)
    assert not any(fuzz.TARGETS[n].selftest for n in fuzz.DEFAULT_TARGETS)


# ---------------------------------------------------------------------------------------------------------
# the harness reports what it must


@needs_atheris
def test_an_undocumented_exception_is_a_crash_and_its_input_reproduces_it(tmp_path: Path) -> None:
    r = fuzz.run_target("selftest-crash", 200, artifacts=tmp_path / "artifacts", workdir=tmp_path)
    assert r.n_crashes >= 1 and r.rejections["ValueError"] > 0 and r.complete
    crash = r.crashes[0]
    assert crash["type"] == "KeyError" and "bench/fuzz.py" in crash["raised_at"]
    replay = subprocess.run([sys.executable, "-m", "bench.fuzz", "--replay", "selftest-crash", crash["input"]],
                            capture_output=True, text=True, cwd=REPO, check=False)
    assert replay.returncode != 0 and "KeyError: 'an undocumented exception'" in replay.stderr


@needs_atheris
def test_a_slow_input_is_a_hang(tmp_path: Path) -> None:
    r = fuzz.run_target("selftest-hang", 50, artifacts=tmp_path / "artifacts", workdir=tmp_path)
    assert r.n_hangs >= 1 and r.n_crashes == 0 and r.slowest_s > fuzz.HANG_S
    assert Path(r.hangs[0]["input"]).read_bytes() == b"slow"


@needs_atheris
def test_a_process_that_dies_on_an_input_is_a_crash_and_the_rest_still_runs(tmp_path: Path) -> None:
    r = fuzz.run_target("selftest-abort", 200, artifacts=tmp_path / "artifacts", workdir=tmp_path)
    assert r.n_crashes >= 1 and r.deaths[0]["kind"] == "deadly signal"
    assert Path(r.deaths[0]["input"]).read_bytes() == b"abort"
    assert r.restarts >= 1 and r.complete and r.inputs >= 200


@needs_atheris
def test_the_command_fails_and_reports_the_crash(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fuzz.json"
    code = fuzz.main(["--target", "selftest-crash", "--runs", "100", "--json", str(out),
                      "--artifacts", str(tmp_path / "artifacts"), "--workdir", str(tmp_path)])
    assert code == 1
    text = capsys.readouterr().out
    assert "| selftest-crash | " in text and "Machine: " in text and "KeyError" in text
    (target,) = json.loads(out.read_text())["targets"]
    assert target["n_crashes"] >= 1 and target["rejections"]["ValueError"] > 0


# ---------------------------------------------------------------------------------------------------------
# regression tests: what the fuzzer found


@pytest.mark.parametrize(("frame", "why"), [
    (gp.DriverHeartbeatFrame(gp.DriverState.ACTIVE, 130, 0.0, 0), "130 is not a DriverFault"),  # type: ignore[arg-type]
    (gp.DriverHeartbeatFrame(gp.DriverState.ACTIVE, -1, 0.0, 0), "-1 is not a DriverFault"),  # type: ignore[arg-type]
    (gp.MotorStatusFrame(gp.MotorState.WALKING, gp.GaitMode.WALK, 0.1, 0.0, 64, 1), "64 is not a MotorFault"),  # type: ignore[arg-type]
])
def test_encode_refuses_fault_bits_that_decode_refuses(frame: gp.Frame, why: str) -> None:
    """can-encode: encode() put unknown flag bits (IntFlag keeps them; -1 became all bits) on the bus, and
    decode() of that very payload raised SignalRangeError."""
    with pytest.raises(gp.EncodeValueError, match=why):
        gp.encode(frame)
    known = dataclasses.replace(frame, faults=3)  # type: ignore[type-var]
    encoded = gp.encode(known)
    assert gp.decode(encoded.arbitration_id, encoded.data) == known


@pytest.fixture
def table_file(tmp_path: Path) -> Path:
    table = np.zeros((LEVELS,) * 3, np.uint8)
    table[10:20, 30:34, 40:44] = 1
    table[30:40, 20:24, 20:24] = 2
    table[50:60, 40:44, 30:34] = 3
    path = tmp_path / "colours.npz"
    save_color_table(path, ColorTable(BEACON_CLASSES, table))
    assert load_color_table(path).class_names == BEACON_CLASSES
    return path


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _flip_in_member(path: Path, member: str) -> bytes:
    """The file with one byte of ``member``'s compressed data changed."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0x55
    return bytes(data)


def _extract_version(path: Path, version: int) -> bytes:
    """The file with the first central directory entry's "version needed to extract" set to ``version``."""
    data = bytearray(path.read_bytes())
    i = data.index(b"PK\x01\x02")
    data[i + 6 : i + 8] = version.to_bytes(2, "little")
    return bytes(data)


def _untokenizable_header(path: Path) -> bytes:
    """The table with its quant_shift member's .npy header missing its closing brace (same length)."""
    header = _npy(np.array(2)).replace(b"}", b" ", 1)
    return _zip(path.with_name("header.npz"), {**_members(path), "quant_shift.npy": header}).read_bytes()


@pytest.mark.parametrize("corrupt", [
    lambda p: _flip_in_member(p, "table.npy"),  # zlib.error or BadZipFile: Bad CRC-32
    lambda p: p.read_bytes()[: len(p.read_bytes()) // 2],  # BadZipFile: File is not a zip file
    lambda p: p.read_bytes().replace(b"PK\x01\x02", b"PK\x01\x03", 1),  # BadZipFile: Bad magic number
    lambda p: _extract_version(p, 80),  # NotImplementedError: zip file version 8.0
    _untokenizable_header,  # tokenize.TokenError: EOF in multi-line statement
], ids=["compressed-data", "truncated", "central-directory", "zip-version-8", "npy-header"])
def test_corrupt_colour_table_archives_raise_color_table_error(table_file: Path, corrupt, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """colour-file: zipfile, zlib and numpy's header parser raised BadZipFile (bad CRC, bad magic numbers,
    truncated directories, …), zlib.error, NotImplementedError and tokenize.TokenError out of
    load_color_table, which caught only OSError, ValueError and EOFError."""
    data = corrupt(table_file)
    assert data != table_file.read_bytes()
    path = tmp_path / "corrupt.npz"
    path.write_bytes(data)
    with pytest.raises(ColorTableError, match=r"corrupt\.npz: not a readable \.npz colour table"):
        load_color_table(path)


def test_colour_table_fields_of_the_wrong_kind_raise_color_table_error(table_file: Path, tmp_path: Path) -> None:
    """colour-fields: a member that is not .npy came back as bytes (AttributeError on .dtype and .shape); a
    string, complex or NaN quant_shift made int() raise; Infinity or deep nesting in the summaries' JSON
    raised OverflowError and RecursionError; a lone .npy file made the ``with`` statement raise."""
    real = _members(table_file)
    path = tmp_path / "t.npz"
    cases = [
        ({"table.npy": b"\x01" * 64}, "field 'table' is not a .npy array"),
        ({"quant_shift.npy": b"2"}, "field 'quant_shift' is not a .npy array"),
        ({"quant_shift.npy": _npy(np.array("two"))}, "field 'quant_shift' must be 2"),
        ({"quant_shift.npy": _npy(np.array(2 + 1j))}, "field 'quant_shift' must be 2"),
        ({"quant_shift.npy": _npy(np.array(np.nan))}, "field 'quant_shift' must be 2"),
        ({"summaries.npy": _npy(np.array('[{"name": "b1", "n_pixels": Infinity, "luma_range": [1, 2], '
                                         '"chroma_bins": 1, "table_cells": 1}]'))}, "field 'summaries' is not valid"),
        ({"summaries.npy": _npy(np.array("[" * 5000 + "]" * 5000))}, "field 'summaries' is not valid"),
    ]
    for change, why in cases:
        _zip(path, {**real, **change})
        with pytest.raises(ColorTableError, match=why):
            load_color_table(path)
    _zip(path, {**real, "quant_shift.npy": _npy(np.array(2.0))})
    assert load_color_table(path).class_names == BEACON_CLASSES  # a float 2.0 is still the shift 2
    lone = tmp_path / "lone.npz"
    lone.write_bytes(_npy(np.zeros(3)))
    with pytest.raises(ColorTableError, match=r"a single array, not an \.npz archive"):
        load_color_table(lone)


_MATRIX = "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"


@pytest.fixture
def calibration_text(tmp_path: Path) -> str:
    k = np.array([[612.5, 0.0, 319.5], [0.0, 611.0, 239.5], [0.0, 0.0, 1.0]])
    path = tmp_path / "camera.yaml"
    save_camera_calibration(path, CameraCalibration(640, 480, k, np.zeros((1, 5))))
    text = path.read_text()
    assert _MATRIX in text
    return text


@pytest.mark.parametrize(("header", "why"), [
    ("   rows: 3\n   dt: d\n", "'cols' must be a positive integer"),  # OpenCV 5.1 wrote out of bounds
    ("   rows: 3\n   cols: -3\n   dt: d\n", "'cols' must be a positive integer"),  # (heap corruption)
    ("   rows: 3\n   cols: 3.5\n   dt: d\n", "'cols' must be a positive integer"),
    ("   cols: 3\n   dt: d\n", "'rows' must be a positive integer"),
    ("   rows: 3\n   cols: 3\n   dt: \"é\"\n", "'dt' must be an OpenCV element type"),  # was UnicodeDecodeError
    ("   rows: 3\n   cols: 3\n   dt: dd\n", "'dt' must be an OpenCV element type"),
    ("   rows: 2\n   cols: 3\n   dt: d\n", r"'data' must be a sequence of rows × cols × channels = 6 numbers"),
])
def test_malformed_matrix_headers_never_reach_opencvs_reader(calibration_text: str, tmp_path: Path, header: str,
                                                             why: str) -> None:
    """calibration: an !!opencv-matrix without ``cols`` (or with a negative one) made OpenCV 5.1's FileNode.mat
    write out of bounds: glibc aborted the fuzzing process later ("free(): invalid next size"); a ``dt`` that
    was not UTF-8 raised UnicodeDecodeError out of the binding. The file is no longer read by OpenCV."""
    path = tmp_path / "bad.yaml"
    path.write_text(calibration_text.replace(_MATRIX, "camera_matrix: !!opencv-matrix\n" + header))
    with pytest.raises(CalibrationFileError, match=r"bad\.yaml: field 'camera_matrix' is not a valid !!opencv-matrix: "
                       + why):
        load_camera_calibration(path)


@pytest.mark.parametrize(("text", "why"), [
    (b"%YAML:1.0\n---\n- 1\n- 2\n", "line 3: expected 'name: value'"),  # was cv2.error: isMap() assertion
    (b"%YAML:1.0\nimage_width: \xd1x\n", "not UTF-8 text"),
    (b"[1, 2]", "line 1: expected 'name: value'"),
    (b"{\"image_width\": 640, \"camera_matrix\": " + b"[" * 100_000 + b"]" * 100_000 + b"}", "JSON: RecursionError"),
    (b"<?xml version=\"1.0\"?>\n<storage><image_width>640</image_width></storage>",
     "XML whose root is <storage>, not <opencv_storage>"),
    (b"<?xml version=\"1.0\"?>\n<opencv_storage><a>1</a>", "XML: no element found"),
])
def test_calibration_files_that_are_not_a_map_of_fields_raise_calibration_file_error(tmp_path: Path, text: bytes,
                                                                                     why: str) -> None:
    """calibration: FileStorage.getNode asserted (cv2.error) when the top level was a sequence."""
    path = tmp_path / "odd.yaml"
    path.write_bytes(text)
    with pytest.raises(CalibrationFileError, match=r"odd\.yaml: not a readable OpenCV FileStorage file: " + why):
        load_camera_calibration(path)


@pytest.mark.skipif(ctypes.util.find_library("c_malloc_debug") is None, reason="no glibc malloc debug library")
def test_a_matrix_without_cols_no_longer_corrupts_the_heap(calibration_text: str, tmp_path: Path) -> None:
    """The heap corruption itself, under glibc's malloc checker (which aborts at the first corrupt free)."""
    path = tmp_path / "nocols.yaml"
    path.write_text(calibration_text.replace(_MATRIX, "camera_matrix: !!opencv-matrix\n   rows: 3\n   dt: d\n"))
    code = ("import sys\nfrom vision.calibration_io import load_camera_calibration\nfrom vision.errors import "
            "CalibrationFileError\nfor _ in range(300):\n    try:\n        load_camera_calibration(sys.argv[1])\n"
            "    except CalibrationFileError:\n        pass\nprint('survived')\n")
    env = {**os.environ, "LD_PRELOAD": str(ctypes.util.find_library("c_malloc_debug")),
           "GLIBC_TUNABLES": "glibc.malloc.check=3"}
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=env,
                          cwd=REPO, check=False, timeout=120)
    assert done.returncode == 0 and "survived" in done.stdout, done.stderr[-2000:]


# The fuzzer's input (167 bytes, a mutated seed) on which cv2.FileStorage never returned, and its minimal form.
_PARSER_HANG = (b"%ra_matrix: !!opencv-matrix\n   rows: 3\n ncv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ "
                b"612.5, 0., 3611., +39.5, 0., 000000003, \n       -%0.0005000]\naerror: 0.31\n")
_PARSER_HANG_MINIMAL = b" s:3\nncv-\n"


@pytest.mark.parametrize("text", [_PARSER_HANG, _PARSER_HANG_MINIMAL, b"%YAML:1.0\n---\n  s: 3\n abc-\n"],
                         ids=["fuzzer-input", "minimal", "indented-document"])
def test_files_that_hung_opencvs_parser_are_refused_at_once(tmp_path: Path, text: bytes) -> None:
    """calibration: OpenCV 5.1's YAML parser looped forever on these (libFuzzer killed the process after 20 s;
    a later run found 65 more such inputs in 20,000). They are not the YAML OpenCV writes: refused at a line."""
    path = tmp_path / "hang.yaml"
    path.write_bytes(text)
    with pytest.raises(CalibrationFileError, match=r"hang\.yaml: not a readable OpenCV FileStorage file: line \d+: "):
        load_camera_calibration(path)


@pytest.mark.parametrize("suffix", ["yaml", "xml", "json"])
def test_what_opencv_writes_reads_back_exactly(tmp_path: Path, suffix: str) -> None:
    """The module's own reader against OpenCV's writer, in each of its formats, with awkward numbers."""
    import cv2

    k = np.array([[612.123456789012345, 0.0, 319.5], [0.0, 1e-300 + 611.0, 239.5], [0.0, 0.0, 1.0]])
    d = np.array([[-0.0, 5e-324, 1.7976931348623157e308, -2.5e-7, 0.1]])
    path = tmp_path / f"camera.{suffix}"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "x: \"quoted\" # not a comment")
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", d)
    fs.write("per_view_errors", np.array([[0.1], [0.2]]))
    fs.release()
    back = load_camera_calibration(path)
    assert back.size == (640, 480)
    assert np.array_equal(back.camera_matrix, k) and np.array_equal(back.dist_coeffs, d)  # OpenCV writes -0. as 0.


def test_colour_table_fields_far_too_big_are_refused_without_formatting_them(table_file: Path,
                                                                            tmp_path: Path) -> None:
    """colour-fields: a 64×64 complex class_names (or format, summaries) was turned into strings element by element
    before being refused: slow enough to count as a hang on a loaded machine."""
    real = _members(table_file)
    path = tmp_path / "big.npz"
    for name, value, why in [
        ("class_names", np.zeros((64, 64), complex), r"'class_names' must list 1 to 255 names, got an array of "
                                                     r"complex128 \(64, 64\)"),
        ("class_names", np.array([], dtype="U2"), "'class_names' must list 1 to 255 names"),
        ("format", np.zeros((64, 64, 64), np.uint8), r"'format' is an array of uint8 \(64, 64, 64\)"),
        ("summaries", np.zeros(1000, complex), "'summaries' is not valid: expected a JSON text"),
    ]:
        _zip(path, {**real, f"{name}.npy": _npy(value)})
        with pytest.raises(ColorTableError, match=why):
            load_color_table(path, expected_classes=None)


def test_set_arguments_that_are_not_utf8_raise_config_error() -> None:
    """config-override: undecodable argv bytes (lone surrogates) were accepted into string knobs, and the
    configuration then could not be written as TOML (UnicodeEncodeError)."""
    with pytest.raises(ConfigError, match=r"--set 'zenoh\.tls\.cert_dir=/certs\\udcff': not UTF-8 text"):
        load_config(None, ["zenoh.tls.cert_dir=/certs\udcff"])
    assert load_config(None, ["zenoh.tls.cert_dir=/certs/é"]).zenoh.tls.cert_dir == "/certs/é"
