"""Tests of the measurement record schema and its file formats (amb_env.records)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from amb_env.records import (
    GROUPS,
    SCHEMA,
    UNITS,
    MeasurementRecord,
    RecordError,
    RecordTruth,
    TruthSegment,
    read_record,
    read_truth,
    truth_path_for,
    write_record,
    write_truth,
)
from amb_env.records import formats as m

ROOT = Path(__file__).resolve().parents[1]
N = 64
EXTS = [".npz", ".mat", ".csv"]


def _record(n: int = N, speed: float | np.ndarray = 2950.0, fs: float = 10_000.0 / 3):
    rng = np.random.default_rng(7)
    return MeasurementRecord(
        fs=fs, test_signal=rng.normal(0, 0.25, (n, 4)),
        displacement=rng.normal(0, 1e-5, (n, 4)) * np.pi, current=rng.normal(0, 0.5, (n, 4)),
        speed_rpm=speed, channels={g: ("x1", "y1", "x2", "y2") for g in GROUPS},
        metadata={"rig": "A", "operator": "test", "gains": [1.5, 2.0], "nested": {"k": None}},
    )


def _assert_same(a: MeasurementRecord, b: MeasurementRecord) -> None:
    assert a.fs == b.fs
    for g in GROUPS:
        assert np.array_equal(getattr(a, g), getattr(b, g)), g
        assert getattr(b, g).dtype == np.float64
    assert np.array_equal(a.speed_rpm, b.speed_rpm)
    assert np.ndim(a.speed_rpm) == np.ndim(b.speed_rpm)
    assert a.channels == b.channels and a.units == b.units and a.metadata == b.metadata


@pytest.mark.parametrize("ext", EXTS)
@pytest.mark.parametrize("per_sample_speed", [False, True])
def test_round_trip_exact(tmp_path, ext, per_sample_speed):
    speed = np.linspace(0.0, 3000.0, N) / 7 if per_sample_speed else 2950.0 / 3
    rec = _record(speed=speed)
    path = write_record(tmp_path / f"run{ext}", rec)
    _assert_same(rec, read_record(path))
    assert os.listdir(tmp_path) == [f"run{ext}"]  # no temporary files left


def test_record_defaults_and_properties():
    z = np.zeros((3, 4))
    rec = MeasurementRecord(fs=1000.0, test_signal=z, displacement=z, current=z, speed_rpm=0)
    assert rec.channels["displacement"] == ("x1", "y1", "x2", "y2")
    assert rec.units == UNITS and rec.metadata == {} and rec.n_samples == 3
    np.testing.assert_array_equal(rec.time_s, [0.0, 1e-3, 2e-3])
    with pytest.raises(RecordError, match="displacement"):
        MeasurementRecord(fs=1000.0, test_signal=z, displacement=z * np.nan, current=z,
                          speed_rpm=0)


def test_mat_is_matlab_friendly(tmp_path):
    path = write_record(tmp_path / "run.mat", _record())
    raw = scipy.io.loadmat(path)
    assert raw["displacement"].shape == (N, 4) and raw["displacement"].dtype == np.float64
    assert raw["schema"][0] == SCHEMA and isinstance(raw["metadata_json"][0], str)
    assert json.loads(raw["metadata_json"][0])["rig"] == "A"


def test_csv_layout(tmp_path):
    text = write_record(tmp_path / "run.csv", _record()).read_text()
    lines = text.splitlines()
    assert lines[0] == f"# schema: {SCHEMA}"
    assert any(ln.startswith("# fs: ") for ln in lines)
    header = next(ln for ln in lines if not ln.startswith("#"))
    assert header.startswith("t_s,u_x1,u_y1,u_x2,u_y2,x_x1,") and header.endswith("i_y2")


def test_convert_units_flag(tmp_path):
    rec = _record()
    payload = m._npz_payload(rec)
    units = dict(UNITS, displacement="um", speed="Hz")
    payload["units"] = np.array(json.dumps(units))
    payload["displacement"] = rec.displacement * 1e6
    payload["speed_rpm"] = np.array(50.0)
    np.savez(tmp_path / "um.npz", **payload)
    with pytest.raises(RecordError, match=r"units.displacement.*'um'.*convert_units=True"):
        read_record(tmp_path / "um.npz")
    got = read_record(tmp_path / "um.npz", convert_units=True)
    np.testing.assert_allclose(got.displacement, rec.displacement, rtol=1e-15)
    assert got.speed_rpm == 3000.0 and got.units == UNITS


BAD_METADATA = """
import numpy as np
from amb_env.records import MeasurementRecord, RecordError
z = np.zeros((64, 4))
try:
    MeasurementRecord(fs=1e3, test_signal=z, displacement=z, current=z, speed_rpm=0.0, metadata=[1, 2])
except RecordError as e:
    print("refused:", e)
else:
    print("accepted")
"""


@pytest.mark.parametrize("bad, found", [([1, 2], r"list \[1, 2\]"), ("x", "str 'x'"), (0, "int 0"),
                                        ({"g": float("nan")}, "nan"), ({"f": object()}, "object")])
def test_metadata_must_be_a_json_dict(bad, found):
    z = np.zeros((N, 4))
    with pytest.raises(RecordError, match=rf"field 'metadata': found .*{found}.*JSON-serialisable dict"):
        MeasurementRecord(fs=1e3, test_signal=z, displacement=z, current=z, speed_rpm=0.0, metadata=bad)


def test_metadata_check_holds_under_python_O():
    """The check is no ``assert``: ``python -O`` (which strips asserts) refuses ``[1, 2]`` too."""
    out = subprocess.run([sys.executable, "-O", "-c", BAD_METADATA], capture_output=True, text=True,
                         check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.startswith("refused:") and "field 'metadata'" in out.stdout, out.stdout + out.stderr


# --- atomicity ------------------------------------------------------------------------


def _partial_then_fail(target, *args, **kwargs):
    if hasattr(target, "write"):  # the writers get an open temporary file
        target.write(b"partial garbage")
    else:
        with open(target, "wb") as fh:
            fh.write(b"partial garbage")
    raise RuntimeError("disk full")


@pytest.mark.parametrize("ext", EXTS)
def test_failed_write_leaves_existing_file_untouched(tmp_path, monkeypatch, ext):
    path = write_record(tmp_path / f"run{ext}", _record())
    before = path.read_bytes()
    monkeypatch.setattr(np, "savez", _partial_then_fail)
    monkeypatch.setattr(scipy.io, "savemat", _partial_then_fail)
    monkeypatch.setattr(m, "_csv_text", lambda rec: _partial_then_fail(os.devnull))
    with pytest.raises(RuntimeError, match="disk full"):
        write_record(path, _record(n=10))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == [path.name]


def test_failed_replace_cleans_temp_file(tmp_path, monkeypatch):
    def boom(src, dst):
        raise OSError("rename failed")

    monkeypatch.setattr(m.os, "replace", boom)
    with pytest.raises(OSError, match="rename failed"):
        write_record(tmp_path / "run.npz", _record())
    assert os.listdir(tmp_path) == []


# --- malformed files -------------------------------------------------------------------


def _npz(**changes):
    def build(path):
        payload = m._npz_payload(_record())
        for k, v in changes.items():
            if v is None:
                payload.pop(k)
            else:
                payload[k] = v(payload[k]) if callable(v) else v
        np.savez(path, **payload)
    return build


def _mat(**changes):
    def build(path):
        payload = m._mat_payload(_record())
        for k, v in changes.items():
            if v is None:
                payload.pop(k)
            else:
                payload[k] = v
        scipy.io.savemat(path, payload, oned_as="column")
    return build


def _csv(edit):
    def build(path):
        path.write_text(edit(m._csv_text(_record())))
    return build


def _truncated(ext, frac=0.5):
    def build(path):
        write_record(path, _record())
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * frac)])
    return build


def _set_cell(text, line_no, col, value):
    lines = text.splitlines()
    data_start = next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 1
    cells = lines[data_start + line_no].split(",")
    cells[col] = value
    lines[data_start + line_no] = ",".join(cells)
    return "\n".join(lines) + "\n"


def _with_nan(a):
    a = a.copy()
    a[5, 2] = np.nan
    return a


UNITS_MM = json.dumps(dict(UNITS, displacement="mm"))
BAD_CHANNELS = json.dumps({g: ["x1", "y1", "x2"] if g == "displacement" else ["x1", "y1", "x2",
                           "y2"] for g in GROUPS})

MALFORMED = [
    ("npz-wrong-shape", ".npz", _npz(displacement=lambda a: a[:, :3]), "displacement"),
    ("npz-3d-array", ".npz", _npz(current=lambda a: a[:, :, None]), "current"),
    ("npz-nan", ".npz", _npz(current=_with_nan), "current"),
    ("csv-inf", ".csv", _csv(lambda t: _set_cell(t, 3, 2, "inf")), "test_signal"),
    ("npz-missing-field", ".npz", _npz(displacement=None), "displacement"),
    ("mat-missing-fs", ".mat", _mat(fs=None), "fs"),
    ("npz-missing-units", ".npz", _npz(units=None), "units"),
    ("npz-units-mm", ".npz", _npz(units=np.array(UNITS_MM)), "units.displacement"),
    ("csv-units-um", ".csv", _csv(lambda t: t.replace('"displacement": "m"',
                                                      '"displacement": "um"')),
     "units.displacement"),
    ("mat-current-mA", ".mat", _mat(units=dict(UNITS, current="mA")), "units.current"),
    ("npz-truncated", ".npz", _truncated(".npz"), "file"),
    ("mat-truncated", ".mat", _truncated(".mat"), "file"),
    ("csv-truncated-mid-row", ".csv", _truncated(".csv", 0.77), "line"),
    ("csv-truncated-at-row", ".csv", _csv(lambda t: "\n".join(t.splitlines()[:-5]) + "\n"),
     "n_samples"),
    ("npz-garbage", ".npz", lambda p: p.write_bytes(b"not a zip archive"), "file"),
    ("npz-empty-file", ".npz", lambda p: p.write_bytes(b""), "file"),
    ("mat-garbage", ".mat", lambda p: p.write_bytes(os.urandom(300)), "file"),
    ("npz-mismatched-length", ".npz", _npz(current=lambda a: a[:-1]), "current"),
    ("mat-mismatched-length", ".mat", _mat(displacement=np.zeros((N + 2, 4))), "displacement"),
    ("npz-fs-zero", ".npz", _npz(fs=np.array(0.0)), "fs"),
    ("mat-fs-negative", ".mat", _mat(fs=-10000.0), "fs"),
    ("mat-fs-nan", ".mat", _mat(fs=np.nan), "fs"),
    ("csv-fs-inf", ".csv", _csv(lambda t: t.replace("# fs: 3333.3333333333335", "# fs: inf")),
     "fs"),
    ("npz-fs-vector", ".npz", _npz(fs=np.array([1.0, 2.0])), "fs"),
    ("unknown-extension", ".txt", lambda p: p.write_text("1,2,3\n"), "extension"),
    ("missing-file", ".npz", lambda p: None, "file"),
    ("npz-non-numeric", ".npz", _npz(displacement=lambda a: a.astype(str)), "displacement"),
    ("mat-non-numeric", ".mat", _mat(current="abc"), "current"),
    ("csv-non-numeric", ".csv", _csv(lambda t: _set_cell(t, 7, 6, "abc")), "displacement"),
    ("npz-complex", ".npz", _npz(test_signal=lambda a: a + 1j), "test_signal"),
    ("npz-too-few-samples", ".npz", _npz(**{g: (lambda a: a[:1]) for g in GROUPS}),
     "test_signal"),
    ("csv-no-data-rows", ".csv", _csv(lambda t: "\n".join(
        ln for ln in t.splitlines() if ln.startswith(("#", "t_s"))).replace(
        "n_samples: 64", "n_samples: 0") + "\n"), "test_signal"),
    ("csv-bad-header-line", ".csv", _csv(lambda t: t.replace("# fs: ", "# fs ")),
     "header line"),
    ("csv-bad-column-row", ".csv", _csv(lambda t: t.replace("x_x2", "x_z2")), "column header"),
    ("csv-missing-fs", ".csv", _csv(lambda t: t.replace("# fs: 3333.3333333333335\n", "")),
     "fs"),
    ("csv-bad-json", ".csv", _csv(lambda t: t.replace('# metadata: {"', "# metadata: {")),
     "metadata"),
    ("csv-time-spacing", ".csv", _csv(lambda t: t.replace("# fs: 3333.3333333333335",
                                                          "# fs: 5000.0")), "t_s"),
    ("csv-empty", ".csv", lambda p: p.write_text(""), "column header"),
    ("npz-channel-count", ".npz", _npz(channels=np.array(BAD_CHANNELS)),
     "channels.displacement"),
    ("csv-channel-count", ".csv", _csv(lambda t: t.replace(
        '"displacement": ["x1", "y1", "x2", "y2"]', '"displacement": ["x1", "y1"]')),
     "channels.displacement"),
    ("npz-speed-negative", ".npz", _npz(speed_rpm=np.array(-5.0)), "speed_rpm"),
    ("mat-speed-nan", ".mat", _mat(speed_rpm=np.nan), "speed_rpm"),
    ("npz-speed-wrong-length", ".npz", _npz(speed_rpm=np.ones(N - 1)), "speed_rpm"),
    ("mat-metadata-not-json", ".mat", _mat(metadata_json="{oops"), "metadata"),
    ("npz-metadata-not-dict", ".npz", _npz(metadata=np.array("[1, 2]")), "metadata"),
    ("mat-wrong-schema", ".mat", _mat(schema="amb-record/99"), "schema"),
]


@pytest.mark.parametrize(("ext", "build", "field"), [c[1:] for c in MALFORMED],
                         ids=[c[0] for c in MALFORMED])
def test_malformed_file_refused(tmp_path, ext, build, field):
    path = tmp_path / f"bad{ext}"
    build(path)
    with pytest.raises(RecordError) as info:
        read_record(path)
    msg = str(info.value)
    assert path.name in msg, msg
    assert field in info.value.field, msg
    assert f"field '{info.value.field}'" in msg and "found" in msg
    assert isinstance(info.value, ValueError)


def test_write_unknown_extension(tmp_path):
    with pytest.raises(RecordError, match="extension"):
        write_record(tmp_path / "run.h5", _record())


# --- ground truth sidecar --------------------------------------------------------------


def _truth():
    segs = (TruthSegment(0, 20, "reference"), TruthSegment(20, 50, "wear", 0.1, 0.6),
            TruthSegment(50, N, "loose_nut", 0.3, 0.3))
    return RecordTruth(N, segs, {"seed": 3, "hidden": {"runout_um": 2.5}})


def test_truth_round_trip_and_expansion(tmp_path):
    truth = _truth()
    path = write_truth(truth_path_for(tmp_path / "run.npz"), truth)
    assert path.name == "run.truth.json"
    assert read_truth(path, n_samples=N) == truth
    idx, sev = truth.state_index(), truth.severity()
    assert idx.shape == sev.shape == (N,)
    assert list(idx[[0, 19, 20, 49, 50]]) == [0, 0, 2, 2, 3]
    assert sev[20] == 0.1 and sev[49] == pytest.approx(0.6) and sev[55] == 0.3
    back = RecordTruth.from_labels(idx, sev, truth.extra)
    assert [(s.start_sample, s.stop_sample, s.state) for s in back.segments] == [
        (s.start_sample, s.stop_sample, s.state) for s in truth.segments]
    np.testing.assert_allclose(back.severity(), sev, rtol=1e-12)
    assert os.listdir(tmp_path) == ["run.truth.json"]


@pytest.mark.parametrize(
    ("segments", "field"),
    [
        ((TruthSegment(0, 10, "reference"),), "segments"),  # does not cover N
        ((TruthSegment(0, 10, "reference"), TruthSegment(12, N, "wear")), "segments[1]"),
        ((TruthSegment(0, N, "cracked"),), "segments[0].state"),
        ((TruthSegment(0, N, "wear", -0.1, 0.2),), "segments[0].severity"),
        ((TruthSegment(0, N, "wear", 0.0, float("nan")),), "segments[0].severity"),
    ],
)
def test_truth_invalid(segments, field):
    with pytest.raises(RecordError) as info:
        RecordTruth(N, segments)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("{not json", "file"),
        ('{"schema": "amb-truth/1", "n_samples": 4}', "schema"),
        ('{"schema": "other", "n_samples": 4, "segments": []}', "schema"),
        ('{"schema": "amb-truth/1", "n_samples": 4, "segments": [{"start": 0}]}',
         "segments[0]"),
        ('{"schema": "amb-truth/1", "n_samples": -1, "segments": []}', "n_samples"),
    ],
)
def test_truth_file_malformed(tmp_path, text, field):
    path = tmp_path / "bad.truth.json"
    path.write_text(text)
    with pytest.raises(RecordError) as info:
        read_truth(path)
    assert info.value.field == field and "bad.truth.json" in str(info.value)


def test_truth_length_mismatch(tmp_path):
    path = write_truth(tmp_path / "run.truth.json", _truth())
    with pytest.raises(RecordError, match="n_samples"):
        read_truth(path, n_samples=N + 1)
