"""Trajectory files and shapes as joint references: timing, geometry, the approach, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcra_sim.config import ArmConfig
from fcra_sim.control import trajectory_files as tf
from fcra_sim.control.tasks import check_task, task_reference
from fcra_sim.twin.kinematics import Kinematics

CFG = ArmConfig()
DT = CFG.control_dt
LEAD = round((tf.APPROACH_S + tf.APPROACH_HOLD_S) / DT)
"""Reference samples before the trajectory's first point (the approach and its hold)."""
SQUARE = "t,x,y,z\n0,375,0,-45\n3,375,40,-45\n6,375,40,-5\n9,375,0,-5\n12,375,0,-45\n"


@pytest.fixture(scope="module")
def kin():
    return Kinematics(CFG)


def test_task_space_csv_is_followed_on_its_clock(tmp_path, kin):
    path = tmp_path / "square.csv"
    path.write_text("# a comment line\n" + SQUARE)
    start = np.full(6, 0.05)
    ref = task_reference(str(path), CFG, start)
    assert np.array_equal(ref.y[0], start)  # from the arm's pose
    assert ref.steps == LEAD + round(12.0 / DT)
    rows = np.array([[float(v) for v in line.split(",")] for line in SQUARE.splitlines()[1:]])
    for t, *p in rows:  # every waypoint reached at its time, to the IK's tolerance
        tool = kin.forward(ref.y[LEAD + round(t / DT)])
        assert np.allclose(tool * 1e3, p, atol=0.02)
    halfway = kin.forward(ref.y[LEAD + round(1.5 / DT)]) * 1e3  # linear between rows
    assert np.allclose(halfway, [375, 20, -45], atol=0.02)
    assert np.all(np.abs(ref.y) <= CFG.joint_range)


def test_joint_space_columns_and_rows_json_and_csv_agree(tmp_path):
    t = [0.0, 1.0, 2.5]
    beta = np.array([[0.0] * 6, [0.2, -0.1, 0.05, 0.0, 0.1, -0.05], [0.0] * 6])
    names = tf.joint_columns(6)
    columns = {"t": t} | {n: beta[:, i].tolist() for i, n in enumerate(names[1:])}
    (tmp_path / "cols.json").write_text(json.dumps(columns))
    rows = [{"t": t[k]} | {n: beta[k, i] for i, n in enumerate(names[1:])} for k in range(3)]
    (tmp_path / "rows.json").write_text(json.dumps(rows))
    lines = [",".join(names)] + [",".join(map(str, [t[k], *beta[k]])) for k in range(3)]
    (tmp_path / "j.csv").write_text("\n".join(lines) + "\n")
    refs = [task_reference(str(tmp_path / f), CFG, np.zeros(6)) for f in
            ("cols.json", "rows.json", "j.csv")]  # fmt: skip
    for ref in refs[1:]:
        assert np.array_equal(ref.y, refs[0].y)
    assert np.allclose(refs[0].y[LEAD + round(1.0 / DT)], beta[1])
    assert refs[0].steps == LEAD + round(2.5 / DT)


def test_columns_match_by_name_whatever_their_order_case_units_or_delimiter(tmp_path):
    plain = tmp_path / "plain.csv"
    plain.write_text(SQUARE)
    other = tmp_path / "other.csv"  # Excel's BOM, semicolons, units, another order
    lines = [line.split(",") for line in SQUARE.splitlines()[1:]]
    other.write_text("\ufeffZ [mm]; Time (s); x [mm]; Y\n"
                     + "".join(f"{z};{t};{x};{y}\n" for t, x, y, z in lines),
                     encoding="utf-8")  # fmt: skip
    wrapped = tmp_path / "wrapped.json"
    rows = [{"y": float(y), "x": float(x), "t": float(t), "z": float(z)} for t, x, y, z in lines]
    wrapped.write_text(json.dumps({"waypoints": rows}))
    ref = tf.read_waypoints(plain, 6)
    for path in (other, wrapped):
        wp = tf.read_waypoints(path, 6)
        assert wp.space == "task"
        assert np.array_equal(wp.t, ref.t) and np.allclose(wp.points, ref.points)


@settings(max_examples=25, deadline=None)
@given(
    gaps=st.lists(st.floats(0.1, 3.0), min_size=2, max_size=8),
    data=st.data(),
)
def test_time_that_does_not_increase_names_its_row(tmp_path_factory, gaps, data):
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    bad = data.draw(st.integers(1, len(t) - 1))
    t[bad] = t[bad - 1] - data.draw(st.floats(0.0, 1.0))
    path = tmp_path_factory.mktemp("t") / "bad.csv"
    path.write_text("t,x,y,z\n" + "".join(f"{float(v)!r},375,0,-45\n" for v in t))
    with pytest.raises(tf.TrajectoryError, match=rf"row {bad + 1} \(line {bad + 2}\), t = "):
        tf.read_waypoints(path, 6)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("t,x,y\n0,1,2\n1,2,3\n", "columns t, x, y; expected t, x, y, z"),
        ("t,x,y,z\n0,375,0,-45\n1,375,abc,-45\n", r"row 2 \(line 3\), y = 'abc' is not a number"),
        ("t,x,y,z\n0,375,0,-45\n1,375,0\n", r"row 2 \(line 3\) has 3 values, the header 4"),
        ("t,x,y,z\n0,375,0,-45\n", "needs at least 2 waypoints, has 1"),
        ("t,x,y,z\n0,375,0,-45\n1,375,nan,-45\n", "y = 'nan' is not finite"),
    ],
)
def test_malformed_files_are_named(tmp_path, text, match):
    path = tmp_path / "f.csv"
    path.write_text(text)
    with pytest.raises(tf.TrajectoryError, match=match):
        check_task(str(path), 6)


def test_malformed_json_and_missing_file(tmp_path):
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(tf.TrajectoryError, match="not valid JSON"):
        tf.read_waypoints(tmp_path / "a.json", 6)
    (tmp_path / "b.json").write_text(json.dumps({"t": [0, 1], "x": [1], "y": [1, 2], "z": [1, 2]}))
    with pytest.raises(tf.TrajectoryError, match="lists of one length"):
        tf.read_waypoints(tmp_path / "b.json", 6)
    with pytest.raises(tf.TrajectoryError, match="no such trajectory file"):
        check_task(str(tmp_path / "missing.csv"), 6)


def test_unreachable_point_and_joint_beyond_range_name_row_and_value(tmp_path):
    (tmp_path / "far.csv").write_text("t,x,y,z\n0,375,0,-45\n2,375,0,-45\n4,600,0,-45\n")
    with pytest.raises(tf.TrajectoryError, match=r"row 3, t = 4 s, \(x, y, z\) = \(600, 0, -45\)"):
        task_reference(str(tmp_path / "far.csv"), CFG, np.zeros(6))
    names = ",".join(tf.joint_columns(6))
    (tmp_path / "j.csv").write_text(f"{names}\n0,0,0,0,0,0,0\n1,0,0,0,1.2,0,0\n")
    with pytest.raises(tf.TrajectoryError, match=r"row 2, beta_4 = 1.2 rad is outside"):
        task_reference(str(tmp_path / "j.csv"), CFG, np.zeros(6))


def test_shapes_have_their_size_period_and_centre(kin):
    wp = tf.shape_waypoints("circle:radius=30,period=4,cycles=2,cy=10,ramp=0", DT)
    centre = np.array([375.0, 10.0, -25.0]) * 1e-3
    assert wp.duration == pytest.approx(8.0)
    assert np.allclose(np.linalg.norm(wp.points - centre, axis=1), 0.030)
    assert np.allclose(wp.points[round(4.0 / DT)], wp.points[0])  # one period later
    ramped = tf.shape_waypoints("circle:radius=30,period=4,cycles=2,cy=10,ramp=1.5", DT)
    speed = np.linalg.norm(np.diff(ramped.points, axis=0), axis=1) / DT  # m/s
    assert ramped.duration == pytest.approx(9.5)  # the two ramps lose half their time each
    assert speed[0] < 1e-3 and speed[-1] < 1e-3  # from rest to rest
    assert speed.max() == pytest.approx(2 * np.pi * 0.030 / 4, rel=1e-3)
    assert np.abs(np.diff(speed)).max() < 3 * 2 * np.pi * 0.030 / 4 / 1.5 * DT  # smooth
    assert np.allclose(ramped.points[-1], ramped.points[0])  # two whole turns
    line = tf.shape_waypoints("line:length=60,period=4", DT)
    assert np.ptp(line.points[:, 1]) == pytest.approx(0.060) and np.ptp(line.points[:, 2]) == 0
    eight = tf.shape_waypoints("figure8", DT)
    assert np.ptp(eight.points[:, 1]) == pytest.approx(0.080, rel=1e-3)
    assert np.ptp(eight.points[:, 2]) == pytest.approx(0.040, rel=1e-3)
    ref = task_reference("circle:radius=30,period=4", CFG, np.zeros(6))
    tool = kin.forward(ref.y[LEAD:])
    assert np.allclose(np.linalg.norm(tool - [0.375, 0.020, -0.025], axis=1), 0.030, atol=2e-5)


@pytest.mark.parametrize(
    ("task", "match"),
    [
        ("spiral:radius=3", "unknown task 'spiral:radius=3'"),
        ("circle:radius=-1", "radius = -1 must be > 0"),
        ("circle:size=3", "'size=3' is not one of radius=..."),
        ("circle:radius=big", "radius = 'big' is not a number"),
    ],
)
def test_bad_task_names_say_what_a_task_can_be(task, match):
    with pytest.raises(tf.TrajectoryError, match=match):
        check_task(task, 6)
