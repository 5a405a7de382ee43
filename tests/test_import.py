"""`fcra import`: CSV/Parquet recordings of another stack into the dataset format, with errors
that name the file, the row and the column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcra_sim import datasets
from fcra_sim.cli import main
from fcra_sim.datasets.collection import collect_dataset
from fcra_sim.datasets.excitation import make_excitation
from fcra_sim.identification.recordings_import import (
    ANGLE_UNITS,
    RATE_UNITS,
    TIME_UNITS,
    RecordingImportError,
    import_table,
    import_tables,
)
from fcra_sim.twin.sim_arm import SimArm


@pytest.fixture(scope="module")
def recording() -> datasets.Dataset:
    """120 periods of PRBS on the twin at 0.5 kg: what the other stack recorded."""
    with SimArm(payload=0.5, seed=3) as arm:
        return collect_dataset(
            arm, make_excitation("prbs"), 120, payload=0.5, rng=np.random.default_rng(3)
        )


def columns_of(ds: datasets.Dataset, units: dict[str, str] | None = None) -> dict[str, np.ndarray]:
    """The dataset as the documented table, each group in its unit (SI by default)."""
    units = {"time": "s", "u": "rad/s", "theta": "rad", "y": "rad", **(units or {})}
    scale = {"time": TIME_UNITS, "u": RATE_UNITS, "theta": ANGLE_UNITS, "y": ANGLE_UNITS}
    named = {"time": ds.time, "u": ds.u, "theta": ds.motor_angles, "y": ds.y}
    out = {}
    for group, values in named.items():
        factor = scale[group][units[group]]
        if values.ndim == 1:
            out[f"time [{units['time']}]"] = values / factor
            continue
        for k in range(values.shape[1]):
            out[f"{group}_{k + 1} [{units[group]}]"] = values[:, k] / factor
    return out


def write(path: Path, cols: dict[str, np.ndarray]) -> Path:
    table = pa.table({name: pa.array(v) for name, v in cols.items()})
    if path.suffix == ".csv":
        pcsv.write_csv(table, path)
    else:
        pq.write_table(table, path)
    return path


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    time=st.sampled_from(sorted(TIME_UNITS)),
    rate=st.sampled_from(sorted(RATE_UNITS)),
    angle=st.sampled_from(sorted(ANGLE_UNITS)),
    suffix=st.sampled_from([".csv", ".parquet"]),
)
def test_a_table_in_any_documented_unit_imports_as_the_recording(
    tmp_path_factory, recording, time, rate, angle, suffix
):
    units = {"time": time, "u": rate, "theta": angle, "y": angle}
    path = write(tmp_path_factory.mktemp("t") / f"rec{suffix}", columns_of(recording, units))
    ds = import_table(path, payload=0.5)
    assert ds.n_samples == 120 and ds.payload == 0.5 and ds.dt == 0.02
    for name in ("u", "y", "motor_angles", "time"):
        np.testing.assert_allclose(
            getattr(ds, name), getattr(recording, name), rtol=1e-12, atol=1e-12
        )
    assert ds.meta["source"] == "import" and ds.meta["imported_from"] == path.name


def test_columns_in_any_order_with_extra_ones_and_a_payload_column(tmp_path, recording):
    cols = columns_of(recording)
    cols = dict(reversed(list(cols.items())))
    cols["temperature [C]"] = np.full(120, 21.0)
    cols["payload [g]"] = np.full(120, 500.0)
    ds = import_table(write(tmp_path / "r.csv", cols))
    assert ds.payload == pytest.approx(0.5)
    np.testing.assert_allclose(ds.y, recording.y, atol=1e-12)
    assert ds.meta["ignored_columns"] == ["temperature [C]"]


def test_the_cli_writes_datasets_that_load(tmp_path, recording, capsys):
    src = write(tmp_path / "arm_0.5kg.csv", columns_of(recording, {"y": "deg", "theta": "deg"}))
    out = tmp_path / "data"
    assert main(["import", str(src), "--payload", "0.5", "--out", str(out)]) == 0
    ds = datasets.load(out / "arm_0.5kg.npz")
    np.testing.assert_allclose(ds.y, recording.y, atol=1e-12)
    assert f"{src} -> {out / 'arm_0.5kg.npz'}" in capsys.readouterr().out


def _error(tmp_path: Path, cols: dict[str, np.ndarray], **options) -> str:
    path = write(tmp_path / "bad.csv", cols)
    with pytest.raises(RecordingImportError) as info:
        import_table(path, **{"payload": 0.5, **options})
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    return message


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(row=st.integers(0, 119), col=st.sampled_from(["u_4", "theta_9", "y_2", "time"]))
def test_a_nan_names_its_row_and_column(tmp_path_factory, recording, row, col):
    cols = columns_of(recording)
    header = next(h for h in cols if h.startswith(f"{col} "))
    cols[header] = cols[header].copy()
    cols[header][row] = np.nan
    message = _error(tmp_path_factory.mktemp("n"), cols)
    assert f"row {row + 1}, column {header!r}: empty, NaN or infinite" in message


def test_a_text_cell_names_its_row_and_column(tmp_path, recording):
    cols: dict = {h: v.tolist() for h, v in columns_of(recording).items()}
    cols["y_3 [rad]"][41] = "n/a?"
    path = tmp_path / "bad.csv"
    pcsv.write_csv(pa.table({h: pa.array([str(x) for x in v]) for h, v in cols.items()}), path)
    with pytest.raises(RecordingImportError, match=r"row 42, column 'y_3 \[rad\]': 'n/a\?' is not"):
        import_table(path, payload=0.5)


def test_time_problems_are_named(tmp_path, recording):
    cols = columns_of(recording)
    jitter = cols["time [s]"].copy()
    jitter[50:] += 0.004  # one step of 24 ms
    assert "rows 50-51, column 'time [s]': non-uniform time, a step of 0.024" in _error(
        tmp_path, {**cols, "time [s]": jitter}
    )
    gap = cols["time [s]"].copy()
    gap[70:] += 0.06  # three missing rows
    assert "rows 70-71, column 'time [s]': a gap of 0.08 s (about 3 missing rows)" in _error(
        tmp_path, {**cols, "time [s]": gap}
    )
    ms = {("time" if h.startswith("time") else h): v for h, v in cols.items()}
    ms["time"] = cols["time [s]"] * 1e3  # milliseconds under a name without a unit
    assert "its median step is 20 s; name the unit (e.g. 'time [ms]')" in _error(tmp_path, ms)
    assert "not dt = 0.01 s" in _error(tmp_path, cols, dt=0.01)


def test_wrong_counts_and_units_are_named(tmp_path, recording):
    cols = columns_of(recording)
    eight = {h: v for h, v in cols.items() if not h.startswith(("u_9", "theta_9"))}
    assert "8 u, 8 theta and 6 y columns; an arm of 3 segments has 9 motors" in _error(
        tmp_path, eight
    )
    gap = {h: v for h, v in cols.items() if not h.startswith("y_4")}
    assert "columns y_1..y_k must run from 1 without a gap: missing ['y_4']" in _error(
        tmp_path, gap
    )
    degrees = {h.replace("[rad]", "") if h.startswith("y_") else h: v for h, v in cols.items()}
    big = int(np.argmax(np.abs(recording.y[:, 1]) > np.deg2rad(1.58)))  # > 1.58 deg on y_2
    degrees["y_2 "] = np.rad2deg(recording.y[:, 1])  # degrees under a name without a unit
    assert big > 0
    message = _error(tmp_path, degrees)
    assert "column 'y_2 ':" in message and "is the column in degrees?" in message
    assert "unknown unit 'furlong' for y_1" in _error(
        tmp_path, {("y_1 [furlong]" if h.startswith("y_1 ") else h): v for h, v in cols.items()}
    )
    rpm = {h.replace("[rad/s]", "") if h.startswith("u_") else h: v for h, v in cols.items()}
    rpm = {h: (v * 30 / np.pi if h.startswith("u_") else v) for h, v in rpm.items()}
    assert "is the column in deg/s or rpm?" in _error(tmp_path, rpm)


def test_payload_must_be_given_and_constant(tmp_path, recording):
    cols = columns_of(recording)
    assert "no payload: give --payload KG" in _error(tmp_path, cols, payload=None)
    load = np.full(120, 1.0)
    load[90] = 2.0
    assert "row 91, column 'payload': the payload changes (1 -> 2 kg)" in _error(
        tmp_path, {**cols, "payload": load}, payload=None
    )


def test_nothing_already_written_is_lost(tmp_path, recording):
    out = tmp_path / "data"
    good = write(tmp_path / "a.csv", columns_of(recording))
    (written,) = import_tables([good], out, payload=0.5)
    before = written.read_bytes()
    with pytest.raises(RecordingImportError, match=r"a\.npz exists; pass --overwrite"):
        import_tables([good], out, payload=0.5)
    cols = columns_of(recording)
    cols["u_1 [rad/s]"] = cols["u_1 [rad/s]"].copy()
    cols["u_1 [rad/s]"][7] = np.inf
    bad = write(tmp_path / "b.csv", cols)
    with pytest.raises(RecordingImportError, match=r"b\.csv: row 8, column 'u_1 \[rad/s\]'"):
        import_tables([good, bad], out, payload=0.5, overwrite=True)
    assert written.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["a.npz"]  # no b.npz, no temporary file
