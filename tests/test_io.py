"""amb_env._io: atomic writes keep the exact name and never lose or corrupt an existing output."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _write_safety import hidden_leftovers, limit_file_size, read_only_dir, run_python

from amb_env._io import atomic_directory, atomic_savefig, atomic_write, atomic_write_bytes, atomic_write_text


@pytest.mark.parametrize("name", ["run.NPZ", "run", "run.npz.bak", "run.npz"])
def test_savez_lands_under_the_exact_name(tmp_path, name):
    path = tmp_path / name
    atomic_write(path, lambda fh: np.savez(fh, x=np.arange(3)))
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    with np.load(path) as z:
        assert z["x"].tolist() == [0, 1, 2]


def test_savemat_and_savefig_keep_the_name(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import scipy.io

    atomic_write(tmp_path / "m.MAT", lambda fh: scipy.io.savemat(fh, {"a": np.ones(2)}))
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    atomic_savefig(fig, tmp_path / "plot", "png")
    plt.close(fig)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.MAT", "plot"]
    assert (tmp_path / "plot").read_bytes()[:4] == b"\x89PNG"
    assert scipy.io.loadmat(tmp_path / "m.MAT")["a"].shape == (1, 2)


def test_failing_writer_keeps_the_existing_file(tmp_path):
    path = tmp_path / "good.json"
    atomic_write_text(path, '{"ok": 1}')

    def broken(fh):
        fh.write(b"partial")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError, match="writer failed"):
        atomic_write(path, broken)
    assert json.loads(path.read_text()) == {"ok": 1}
    assert hidden_leftovers(tmp_path) == []


def test_directory_in_place_of_a_file_is_refused(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a directory"):
        atomic_write_bytes(tmp_path, b"x")


def test_read_only_directory_keeps_the_existing_file(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    atomic_write_bytes(folder / "good.bin", b"good")
    with read_only_dir(folder), pytest.raises(OSError):
        atomic_write_bytes(folder / "good.bin", b"new")
    assert (folder / "good.bin").read_bytes() == b"good"
    assert hidden_leftovers(folder) == []


def test_full_disk_keeps_the_existing_file(tmp_path):
    path = tmp_path / "good.npz"
    atomic_write(path, lambda fh: np.savez(fh, x=np.zeros(10)))
    before = path.read_bytes()
    code = ("import numpy as np; from amb_env._io import atomic_write; "
            f"atomic_write({str(path)!r}, lambda fh: np.savez(fh, x=np.zeros(1_000_000)))")
    run = run_python(code, preexec_fn=limit_file_size(256 * 1024))
    assert run.returncode != 0 and "File too large" in run.stderr
    assert path.read_bytes() == before
    assert hidden_leftovers(tmp_path) == []


def test_atomic_directory_swaps_the_whole_set(tmp_path):
    out = tmp_path / "set"
    with atomic_directory(out) as d:
        (d / "a.txt").write_text("1")
        (d / "b.txt").write_text("1")
    with atomic_directory(out) as d:
        (d / "a.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]  # the old set is gone as a whole
    assert (out / "a.txt").read_text() == "2"
    assert hidden_leftovers(tmp_path) == []


def test_atomic_directory_keeps_the_old_set_on_failure(tmp_path):
    out = tmp_path / "set"
    with atomic_directory(out) as d:
        (d / "model.json").write_text("old model")
        (d / "report.md").write_text("old report")
    with pytest.raises(RuntimeError), atomic_directory(out) as d:
        (d / "model.json").write_text("new model")
        raise RuntimeError("report failed")
    assert (out / "model.json").read_text() == "old model"
    assert (out / "report.md").read_text() == "old report"
    assert hidden_leftovers(tmp_path) == []


def test_atomic_directory_refuses_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError), atomic_directory(tmp_path / "f"):
        pass


def test_feature_extractor_npz_keeps_the_name(tmp_path):
    from detectors.pipeline import _atomic_npz

    _atomic_npz(tmp_path / "EX.NPZ", a=np.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["EX.NPZ"]


def test_atomic_write_many_renames_nothing_when_one_writer_fails(tmp_path):
    from amb_env._io import atomic_write_many

    atomic_write_many({tmp_path / "run.npz": lambda fh: fh.write(b"old record"),
                       tmp_path / "run.truth.json": lambda fh: fh.write(b"old truth")})

    def broken(fh):
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        atomic_write_many({tmp_path / "run.npz": lambda fh: fh.write(b"new record"),
                           tmp_path / "run.truth.json": broken})
    assert (tmp_path / "run.npz").read_bytes() == b"old record"
    assert (tmp_path / "run.truth.json").read_bytes() == b"old truth"
    assert hidden_leftovers(tmp_path) == []


def test_discrepancy_output_set_survives_a_failing_report(tmp_path, monkeypatch):
    import amb_env.discrepancy.report as report
    from amb_env.discrepancy.workflow import _write_set

    out = tmp_path / "disc"
    out.mkdir()
    for name in ("augmented_model.json", "report.json", "report.md"):
        (out / name).write_text(f"old {name}")

    def fail(folder, result):
        raise RuntimeError("plotting failed")

    monkeypatch.setattr(report, "write_report", fail)
    with pytest.raises(RuntimeError, match="plotting failed"):
        _write_set(out, {"named_effects": [{"name": "computation_delay", "parameters": {"delay_s": 5e-5}}],
                         "calibrated": []}, "A", [], 2500.0, None)
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        n: f"old {n}" for n in ("augmented_model.json", "report.json", "report.md")}
    assert hidden_leftovers(tmp_path) == []


def test_discrepancy_output_dir_with_foreign_files_is_refused(tmp_path):
    from amb_env.discrepancy.report import check_output_dir

    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="thesis.tex"):
        check_output_dir(tmp_path)
    check_output_dir(tmp_path / "new")  # absent: fine
