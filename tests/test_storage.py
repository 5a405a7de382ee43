"""Atomic writes and resumable results: a file is the old one or the new one, never a mix; a
bad input or a killed writer leaves what was saved; a partial or edited result is never
trusted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim import storage

matplotlib.use("Agg")

JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=60, deadline=None)
@given(value=JSON, fingerprint=st.text(min_size=1))
def test_results_round_trip_and_other_fingerprints_are_not_fresh(
    tmp_path_factory, value, fingerprint
) -> None:
    path = tmp_path_factory.mktemp("r") / "cell.json"
    storage.save_result(path, value, fingerprint)
    assert storage.load_result(path) == storage.StoredResult(fingerprint, value)
    assert storage.fresh_result(path, fingerprint) == value
    assert storage.fresh_result(path, fingerprint + "x") is None


@settings(max_examples=40, deadline=None)
@given(value=st.dictionaries(st.text(), st.floats(allow_nan=False), min_size=1), cut=st.data())
def test_a_partial_or_edited_result_is_not_a_result(tmp_path_factory, value, cut) -> None:
    path = tmp_path_factory.mktemp("r") / "cell.json"
    storage.save_result(path, value, "fp")
    whole = path.read_bytes()
    n = cut.draw(st.integers(0, len(whole) - 2))  # at least the closing brace goes
    path.write_bytes(whole[:n])
    assert storage.load_result(path) is None
    stored = json.loads(whole)
    stored["value"] = {**stored["value"], "extra": 1.0}  # edited: the checksum no longer holds
    path.write_text(json.dumps(stored))
    assert storage.load_result(path) is None
    assert storage.load_result(path.with_name("missing.json")) is None


def test_nan_is_kept_in_results_and_refused_in_plain_json(tmp_path: Path) -> None:
    path = tmp_path / "cell.json"
    storage.save_result(path, {"mae_deg": float("nan")}, "fp")
    assert np.isnan(storage.fresh_result(path, "fp")["mae_deg"])
    with pytest.raises(ValueError, match="not JSON compliant"):
        storage.write_json(tmp_path / "report.json", {"x": float("inf")})
    assert not (tmp_path / "report.json").exists()


def test_bad_input_leaves_the_saved_file_and_no_temporaries(tmp_path: Path) -> None:
    path = tmp_path / "report.json"
    storage.write_json(path, {"good": 1})
    with pytest.raises(TypeError):
        storage.write_json(path, {"bad": object()})
    with pytest.raises(RuntimeError, match="midway"), storage.atomic_file(path, "w") as f:
        f.write('{"half": ')
        raise RuntimeError("midway")
    assert json.loads(path.read_text()) == {"good": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)


def test_arrays_and_figures_are_written_whole(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    u = np.arange(12.0).reshape(4, 3)
    storage.write_npz(tmp_path / "a.npz", u=u)
    np.testing.assert_array_equal(np.load(tmp_path / "a.npz")["u"], u)
    with pytest.raises(ValueError, match=r"must end in \.npz"):
        storage.write_npz(tmp_path / "a.np", u=u)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    storage.save_figure(fig, tmp_path / "f.png", dpi=40)
    storage.save_figure(fig, tmp_path / "f.svg")
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:400]


WRITER = """
import sys
from fcra_sim.storage import write_bytes
a, b = b"a" * 4_000_000, b"b" * 4_000_000
print("writing", flush=True)
while True:
    write_bytes(sys.argv[1], a)
    write_bytes(sys.argv[1], b)
"""


def test_a_killed_writer_leaves_the_old_or_the_new_file(tmp_path: Path) -> None:
    """``kill -9`` in the middle of a loop of 4 MB writes: the file is one of them, whole;
    what the writer left is removed by ``remove_temporaries``."""
    path = tmp_path / "data.bin"
    for delay in (0.3, 0.7):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        data = path.read_bytes()
        assert data in (b"a" * 4_000_000, b"b" * 4_000_000)
        left = storage.remove_temporaries(tmp_path, "data.bin")
        assert all(name.startswith(".data.bin.") and name.endswith(".tmp") for name in left)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["data.bin"]
