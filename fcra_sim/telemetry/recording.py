"""Log a closed-loop run to Rerun (``.rrd`` file and/or a live viewer).

A :class:`Recorder` is called once per control step. The call only copies the step's numbers
into preallocated buffers; every ``flush_every`` steps (and on :meth:`Recorder.close`) the
buffered block goes out as one ``send_columns`` call per entity. Measured on the 2-core dev
machine (3-segment twin, every field and the 3D arm from MjData): ``log_step`` about 20 us
median, a 500-step block flush about 20-30 ms; logging the same 30 scalars with ``rr.log``
costs about 0.7 ms per step. Lower ``flush_every`` for a live viewer or a hard real-time loop
(the flush runs inside the ``log_step`` that fills the block).

Timelines:
    ``step``: control-step counter, 0, 1, 2, ... (sequence).
    ``time``: time of the step, s (duration; the ``t`` passed to :meth:`Recorder.log_step`).

Entity paths (units SI; names beta_1..beta_2n and theta_1..theta_3n follow the numbering of
docs/architecture.md):

=================================  ====================  =======================================
path                               archetype             value
=================================  ====================  =======================================
``/joints/beta_i/y``               Scalars               measured joint angle, rad
``/joints/beta_i/y_ref``           Scalars               reference joint angle, rad
``/motors/theta_j/u``              Scalars               motor velocity command sent, rad/s
``/motors/theta_j/u_ref``          Scalars               reference motor velocity, rad/s
``/solver/solve_time``             Scalars               controller solve time, s
``/dsa/scores``                    Scalars (M series)    DSA score ||K_j|| of every dataset
``/dsa/choice``                    Scalars               index of the selected dataset
``/world``                         ViewCoordinates       base frame, z up (static)
``/world/arm/links``               LineStrips3D          chain of link points (base to tip), m
``/world/arm/joints``              Points3D              the same points as dots, m
``/world/arm/cables``              Capsules3D            every cable, one solid per straight run
                                                         between two guides (radius: the
                                                         tendon's width), m
``/world/arm/solids/boxes``        Boxes3D               the model's box geoms, posed, m
``/world/arm/solids/capsules``     Capsules3D            its capsule geoms, m
``/world/arm/solids/cylinders``    Cylinders3D           its cylinder geoms, m
``/world/arm/solids/spheres``      Ellipsoids3D          its sphere and ellipsoid geoms, m
``/world/arm/end_effector``        Points3D              end-effector position, m
``/world/arm/end_effector_ref``    Points3D              reference end-effector position, m
``/world/ee_path``                 LineStrips3D          whole end-effector path (static, on close)
``/world/ee_ref_path``             LineStrips3D          whole reference path (static, on close)
=================================  ====================  =======================================

Entities of optional values (``u_ref``, ``solve_time``, ``scores``, ``choice``, the 3D arm)
appear only if the value was given on at least one step; steps where it was ``None`` have no
row. Series styles (names, colours) are logged once as static ``SeriesLines``.

The 3D arm comes from either ``arm_model`` (a ``mujoco.MjModel``) plus ``data`` (its
``MjData``) on each step: the link chain, the cables and the solids as
:class:`~fcra_sim.telemetry.geometry.ArmGeometry` reads them (the positions ``data`` holds,
from its last forward pass; the recorder recomputes nothing). Or from explicit
``body_positions`` (and ``ee_position``) on each step, for an arm without a simulator
(forward kinematics of the real arm).

Sinks: the ``.rrd`` file, and optionally a live viewer: ``spawn=True`` starts one (the
``rerun`` binary of rerun-sdk) and streams to it, ``connect=URL`` streams to a running one
(``rerun`` started by hand, or a remote viewer). :func:`add_rerun_arguments` gives every
command that records the same ``--rerun-spawn`` / ``--rerun-connect [URL]`` flags and
:func:`recorder_factory` turns them into a ``Recorder`` constructor.

Example (view the file with ``rerun runs/demo.rrd``)::

    with SimArm(payload=1.0) as arm, Recorder(
        "runs/demo.rrd", arm.n_joints, arm.n_motors, arm_model=arm.model
    ) as rec:
        for k in range(T):
            obs = arm.get_observation()
            res = mpc.solve(u_ini, y_ini, y_ref[k])
            sent = arm.send_action(res.u[0])
            rec.log_step(obs.time, obs.joint_angles, y_ref[k], sent, u_ref=u_tar[k],
                         solve_time=res.solve_time, scores=scores, choice=j, data=arm.data)
"""

from __future__ import annotations

import argparse
import functools
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fcra_sim.telemetry.geometry import SHAPES, ArmGeometry, quaternions, z_to

if TYPE_CHECKING:  # rerun loads on first use: the CLI builds its flags without it
    import mujoco
    import rerun.blueprint as rrb

_MEASURED_COLOR = (31, 119, 180)
_REFERENCE_COLOR = (255, 127, 14)
_LINK_COLOR = (90, 90, 90)
_CABLE_COLOR = (200, 60, 40)
_EE_COLOR = (31, 119, 180)
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
"""Where ``rerun`` (the viewer started by hand) listens, and ``--rerun-connect``'s default."""


class _Column:
    """A preallocated [flush_every, *shape] float buffer with a per-row 'given' mask."""

    def __init__(self, rows: int, shape: tuple[int, ...]):
        self.values = np.zeros((rows, *shape))
        self.given = np.zeros(rows, dtype=bool)

    def put(self, row: int, value: Any) -> None:
        if value is None:
            self.given[row] = False
            return
        self.values[row] = value
        self.given[row] = True


class _Window:
    """The steps one flush sends: the first ``n`` buffered rows, their step numbers [n] and
    times [n], s."""

    def __init__(self, n: int, step: np.ndarray, time: np.ndarray):
        self.n, self.step, self.time = n, step, time

    def given(self, col: _Column) -> tuple[np.ndarray, list[Any]] | None:
        """``(values, indexes)``: the rows of ``col`` given in the window, [T', *shape], and
        their Rerun step and time columns; None where no row is given."""
        import rerun as rr

        mask = col.given[: self.n]
        if not mask.any():
            return None
        indexes = [
            rr.TimeColumn("step", sequence=self.step[mask]),
            rr.TimeColumn("time", duration=self.time[mask]),
        ]
        return col.values[: self.n][mask], indexes


def _put_lazily(col: _Column | None, rows: int, row: int, value: Any) -> _Column | None:
    """``col`` with ``value`` put in ``row``; a series whose size is known only from its first
    value gets its column then (None until a value is given)."""
    if col is None:
        if value is None:
            return None
        col = _Column(rows, np.shape(value))
    col.put(row, value)
    return col


class Recorder:
    """Log one closed-loop run, step by step, to a Rerun recording.

    Args:
        path: ``.rrd`` file to write (parent folders are created); None for no file.
        n_joints: 2n, the length of y and y_ref.
        n_motors: 3n, the length of u and u_ref.
        arm_model: the twin's ``mujoco.MjModel``; with it, ``log_step(data=...)`` logs the arm
            in 3D (links, cables, end effector).
        application_id: Rerun application id (the viewer groups recordings by it).
        recording_name: shown in the viewer's recording list.
        dataset_names: [M] names of the DSA datasets (e.g. "1.0 kg"); default "dataset j".
        joint_names: [2n] names; default beta_1..beta_2n.
        motor_names: [3n] names; default theta_1..theta_3n.
        flush_every: steps buffered before a block is sent (memory per step is small; a live
            viewer updates once per block).
        spawn: also start a Rerun viewer and stream to it (never by default).
        connect: also stream to the Rerun viewer (gRPC server) at this URL, e.g.
            ``DEFAULT_VIEWER_URL``; not with ``spawn``.
        ee_site: name of the end-effector site in ``arm_model`` (default "ee", else the last
            site).

    Use as a context manager, or call :meth:`close` at the end: nothing reaches the file
    before the first block is sent.
    """

    def __init__(
        self,
        path: str | Path | None,
        n_joints: int,
        n_motors: int,
        arm_model: mujoco.MjModel | None = None,
        application_id: str = "fcra",
        recording_name: str | None = None,
        dataset_names: Sequence[str] | None = None,
        joint_names: Sequence[str] | None = None,
        motor_names: Sequence[str] | None = None,
        flush_every: int = 500,
        spawn: bool = False,
        ee_site: str | None = None,
        connect: str | None = None,
    ):
        import rerun as rr

        if path is None and not spawn and connect is None:
            raise ValueError("Recorder: give a path, spawn=True, connect=URL, or a path and one")
        if spawn and connect is not None:
            raise ValueError("Recorder: spawn starts its own viewer; do not also give connect")
        if flush_every < 1:
            raise ValueError(f"Recorder: flush_every must be >= 1, got {flush_every}")
        self.path = None if path is None else Path(path)
        self.n_joints = int(n_joints)
        self.n_motors = int(n_motors)
        self.joint_names = list(joint_names or [f"beta_{i + 1}" for i in range(self.n_joints)])
        self.motor_names = list(motor_names or [f"theta_{j + 1}" for j in range(self.n_motors)])
        if len(self.joint_names) != self.n_joints or len(self.motor_names) != self.n_motors:
            raise ValueError("Recorder: joint_names/motor_names disagree with n_joints/n_motors")
        self.dataset_names = None if dataset_names is None else list(dataset_names)
        self.flush_every = int(flush_every)
        self._geometry = None if arm_model is None else ArmGeometry(arm_model, ee_site)

        self._rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        blueprint = self.blueprint()
        sinks: list[Any] = []
        if spawn:
            self._rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        elif connect is not None:
            sinks.append(rr.GrpcSink(connect))
        if self.path is not None:
            sinks.append(rr.FileSink(str(self._prepare(self.path))))
        self._rec.set_sinks(*sinks, default_blueprint=blueprint)
        if recording_name is not None:
            self._rec.send_recording_name(recording_name)
        self._rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_styles()

        rows = self.flush_every
        self._step = np.zeros(rows, dtype=np.int64)
        self._time = np.zeros(rows)
        self._cols: dict[str, _Column] = {
            "y": _Column(rows, (self.n_joints,)),
            "y_ref": _Column(rows, (self.n_joints,)),
            "u": _Column(rows, (self.n_motors,)),
            "u_ref": _Column(rows, (self.n_motors,)),
            "solve_time": _Column(rows, ()),
            "choice": _Column(rows, ()),
            "ee": _Column(rows, (3,)),
            "ee_ref": _Column(rows, (3,)),
        }
        self._scores: _Column | None = None
        self._links: _Column | None = None
        self._cables: _Column | None = None
        self._solids: _Column | None = None
        self._ee_path: list[np.ndarray] = []
        self._ee_ref_path: list[np.ndarray] = []
        self._row = 0
        self._n_steps = 0
        self._closed = False

    @staticmethod
    def _prepare(path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    # -- per step ------------------------------------------------------------------------
    def log_step(
        self,
        t: float,
        y: np.ndarray,
        y_ref: np.ndarray,
        u: np.ndarray,
        u_ref: np.ndarray | None = None,
        solve_time: float | None = None,
        scores: np.ndarray | None = None,
        choice: int | None = None,
        data: mujoco.MjData | None = None,
        body_positions: np.ndarray | None = None,
        ee_position: np.ndarray | None = None,
        ee_ref: np.ndarray | None = None,
    ) -> None:
        """Buffer one control step.

        Args:
            t: time of the step, s.
            y: [2n] measured joint angles, rad.
            y_ref: [2n] reference joint angles, rad.
            u: [3n] motor velocities sent, rad/s.
            u_ref: [3n] reference motor velocities, rad/s.
            solve_time: controller solve time, s.
            scores: [M] DSA scores (the same M on every step that has them).
            choice: index of the selected dataset.
            data: the twin's ``mujoco.MjData`` (needs ``arm_model``): links, cables and end
                effector are read from it.
            body_positions: [B, 3] link chain points, m (base to tip), for an arm without a
                simulator; ignored when ``data`` is given.
            ee_position: [3] end-effector position, m (default: from ``data``, else the last
                of ``body_positions``).
            ee_ref: [3] reference end-effector position, m.
        """
        if self._closed:
            raise RuntimeError("Recorder: log_step after close")
        r = self._row
        self._step[r] = self._n_steps
        self._time[r] = t
        cols = self._cols
        cols["y"].put(r, y)
        cols["y_ref"].put(r, y_ref)
        cols["u"].put(r, u)
        cols["u_ref"].put(r, u_ref)
        cols["solve_time"].put(r, solve_time)
        cols["choice"].put(r, choice)
        cols["ee_ref"].put(r, ee_ref)
        if scores is not None and self._scores is None:
            self._log_score_style(len(scores))
        self._scores = _put_lazily(self._scores, self.flush_every, r, scores)
        self._put_arm(r, data, body_positions, ee_position)
        if ee_ref is not None:
            self._ee_ref_path.append(np.array(ee_ref, dtype=float))
        self._row += 1
        self._n_steps += 1
        if self._row == self.flush_every:
            self.flush()

    def _put_arm(
        self,
        r: int,
        data: mujoco.MjData | None,
        body_positions: np.ndarray | None,
        ee_position: np.ndarray | None,
    ) -> None:
        links = cables = solids = None
        if data is not None:
            if self._geometry is None:
                raise ValueError("Recorder.log_step: data given but the Recorder has no arm_model")
            links = self._geometry.link_points(data)
            cables = self._geometry.cable_points(data)
            solids = self._geometry.solid_poses(data)
            if ee_position is None:
                ee_position = links[-1]
        elif body_positions is not None:
            links = np.asarray(body_positions, dtype=float)
            if ee_position is None:
                ee_position = links[-1]
        self._links = _put_lazily(self._links, self.flush_every, r, links)
        self._cables = _put_lazily(self._cables, self.flush_every, r, cables)
        if solids is not None and self._solids is None:
            self._log_solid_styles()
        self._solids = _put_lazily(self._solids, self.flush_every, r, solids)
        self._cols["ee"].put(r, ee_position)
        if ee_position is not None:
            self._ee_path.append(np.array(ee_position, dtype=float))

    # -- sending -------------------------------------------------------------------------
    def flush(self) -> None:
        """Send the buffered steps now (called every ``flush_every`` steps and on close)."""
        n = self._row
        if n == 0:
            return
        window = _Window(n, self._step[:n], self._time[:n])
        cols = self._cols
        for i, name in enumerate(self.joint_names):
            self._send_scalars(f"/joints/{name}/y", cols["y"], window, i)
            self._send_scalars(f"/joints/{name}/y_ref", cols["y_ref"], window, i)
        for j, name in enumerate(self.motor_names):
            self._send_scalars(f"/motors/{name}/u", cols["u"], window, j)
            self._send_scalars(f"/motors/{name}/u_ref", cols["u_ref"], window, j)
        self._send_scalars("/solver/solve_time", cols["solve_time"], window)
        self._send_scalars("/dsa/choice", cols["choice"], window)
        if self._scores is not None:
            self._send_scalars("/dsa/scores", self._scores, window)
        self._send_points("/world/arm/end_effector", cols["ee"], window, _EE_COLOR)
        self._send_points("/world/arm/end_effector_ref", cols["ee_ref"], window, _REFERENCE_COLOR)
        if self._links is not None:
            self._send_links(window)
        if self._cables is not None:
            self._send_cables(window)
        if self._solids is not None:
            self._send_solids(window)
        self._row = 0

    def _send_scalars(
        self, entity: str, col: _Column, window: _Window, i: int | None = None
    ) -> None:
        import rerun as rr

        given = window.given(col)
        if given is None:
            return
        values, indexes = given
        if i is not None:
            values = values[:, i]
        self._rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))

    def _send_points(
        self, entity: str, col: _Column, window: _Window, color: tuple[int, int, int]
    ) -> None:
        import rerun as rr

        given = window.given(col)
        if given is None:
            return
        points, indexes = given
        self._rec.send_columns(
            entity,
            indexes=indexes,
            columns=rr.Points3D.columns(
                positions=points,
                colors=np.tile(color, (len(points), 1)),
                radii=np.full(len(points), 0.006),
            ),
        )

    def _send_links(self, window: _Window) -> None:
        import rerun as rr

        assert self._links is not None
        given = window.given(self._links)
        if given is None:
            return
        chains, indexes = given  # [T, B, 3]: one strip of B points per row
        rows, n_points = chains.shape[:2]
        self._rec.send_columns(
            "/world/arm/links",
            indexes=indexes,
            columns=rr.LineStrips3D.columns(strips=chains).partition(np.ones(rows, int)),
        )
        self._rec.send_columns(
            "/world/arm/joints",
            indexes=indexes,
            columns=rr.Points3D.columns(positions=chains.reshape(-1, 3)).partition(
                np.full(rows, n_points)
            ),
        )

    def _send_cables(self, window: _Window) -> None:
        """Each cable as capsules between consecutive wrap points: one end at the first
        point, +Z of the capsule along the run, length the distance to the next point."""
        import rerun as rr

        col, geometry = self._cables, self._geometry
        assert col is not None and geometry is not None
        given = window.given(col)
        if given is None:
            return
        points, indexes = given  # [T, P, 3]
        start = points[:, geometry.segment_start].reshape(-1, 3)
        run = points[:, geometry.segment_end].reshape(-1, 3) - start
        lengths = np.linalg.norm(run, axis=1)
        per_row = np.full(len(points), len(geometry.segment_start))
        self._rec.send_columns(
            "/world/arm/cables",
            indexes=indexes,
            columns=rr.Capsules3D.columns(
                translations=start,
                quaternions=z_to(run / np.maximum(lengths, 1e-12)[:, None]),
                lengths=lengths,
            ).partition(per_row),
        )

    def _send_solids(self, window: _Window) -> None:
        """The model's geoms at their world poses, one entity per Rerun shape."""
        import rerun as rr

        col, geometry = self._solids, self._geometry
        assert col is not None and geometry is not None
        given = window.given(col)
        if given is None:
            return
        poses, indexes = given  # [T, G, 12]: position, then the rotation row by row
        rows = len(poses)
        for kind, archetype in SHAPES.items():
            entity = f"/world/arm/solids/{kind}"
            ids = geometry.solids[kind]
            if len(ids) == 0:
                continue
            pose = poses[:, ids].reshape(-1, 12)
            centers, rot = pose[:, :3], pose[:, 3:].reshape(-1, 3, 3)
            rotations = quaternions(rot)
            if kind == "capsules":  # Rerun's capsule starts at its translation, along +Z
                half = np.tile(geometry.half_length[ids], rows)
                fields = {"translations": centers - rot[:, :, 2] * half[:, None]}
            else:
                fields = {"centers": centers}
            self._rec.send_columns(
                entity,
                indexes=indexes,
                columns=getattr(rr, archetype)
                .columns(quaternions=rotations, **fields)
                .partition(np.full(rows, len(ids))),
            )

    # -- static styling and layout -------------------------------------------------------
    def _log_styles(self) -> None:
        import rerun as rr

        log = self._rec.log
        series = [
            ("joints", self.joint_names, "y", "rad"),
            ("motors", self.motor_names, "u", "rad/s"),
        ]
        for group, names, value, unit in series:
            for name in names:
                for suffix, label, color in (
                    ("", "", _MEASURED_COLOR),
                    ("_ref", " ref", _REFERENCE_COLOR),
                ):
                    log(
                        f"/{group}/{name}/{value}{suffix}",
                        rr.SeriesLines(names=f"{name}{label} ({unit})", colors=color),
                        static=True,
                    )
        log("/solver/solve_time", rr.SeriesLines(names="solve time (s)"), static=True)
        log("/dsa/choice", rr.SeriesPoints(names="selected dataset", marker_sizes=2.0), static=True)
        log(
            "/world/arm/links",
            rr.LineStrips3D.from_fields(colors=_LINK_COLOR, radii=0.004),
            static=True,
        )
        log(
            "/world/arm/joints",
            rr.Points3D.from_fields(colors=_LINK_COLOR, radii=0.008),
            static=True,
        )

    def _log_solid_styles(self) -> None:
        """Sizes and colours of the geoms and cables (static; the poses come per step)."""
        import rerun as rr

        g = self._geometry
        assert g is not None
        log = self._rec.log
        if len(g.segment_start):
            log(
                "/world/arm/cables",
                rr.Capsules3D.from_fields(
                    radii=g.segment_radius, colors=_CABLE_COLOR, fill_mode="solid"
                ),
                static=True,
            )
        for kind, archetype in SHAPES.items():
            entity = f"/world/arm/solids/{kind}"
            ids = g.solids[kind]
            if len(ids) == 0:
                continue
            log(
                entity,
                getattr(rr, archetype).from_fields(
                    colors=g.rgba[ids], fill_mode="solid", **g.shape(kind)
                ),
                static=True,
            )

    def _log_score_style(self, m: int) -> None:
        import rerun as rr

        names = self.dataset_names or [f"dataset {j}" for j in range(m)]
        if len(names) != m:
            raise ValueError(f"Recorder: {len(names)} dataset_names for {m} scores")
        self._rec.log("/dsa/scores", rr.SeriesLines(names=names), static=True)

    def blueprint(self) -> rrb.Blueprint:
        """The default layout: 3D arm and solver/DSA plots left, joint and motor plots right."""
        import rerun.blueprint as rrb

        joints = [
            rrb.TimeSeriesView(origin=f"/joints/{name}", name=name) for name in self.joint_names
        ]
        motors = [
            rrb.TimeSeriesView(origin=f"/motors/{name}", name=name) for name in self.motor_names
        ]
        left = rrb.Vertical(
            rrb.Spatial3DView(origin="/world", name="arm"),
            rrb.TimeSeriesView(origin="/solver", name="solve time"),
            rrb.TimeSeriesView(origin="/dsa", name="DSA scores and choice"),
            row_shares=[3, 1, 1],
        )
        right = rrb.Tabs(
            rrb.Grid(*joints, grid_columns=2, name="joints: y, y_ref"),
            rrb.Grid(*motors, grid_columns=3, name="motors: u, u_ref"),
        )
        return rrb.Blueprint(
            rrb.Horizontal(left, right, column_shares=[2, 3]), collapse_panels=True
        )

    # -- end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Send what is buffered, the whole end-effector path, and close the file. Idempotent."""
        import rerun as rr

        if self._closed:
            return
        self.flush()
        for entity, path, color in (
            ("/world/ee_path", self._ee_path, _EE_COLOR),
            ("/world/ee_ref_path", self._ee_ref_path, _REFERENCE_COLOR),
        ):
            if len(path) > 1:
                self._rec.log(
                    entity,
                    rr.LineStrips3D([np.stack(path)], colors=color, radii=0.0015),
                    static=True,
                )
        self._rec.flush()
        self._rec.disconnect()
        self._closed = True

    @property
    def n_steps(self) -> int:
        """Steps logged so far."""
        return self._n_steps

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# -- command-line flags ---------------------------------------------------------------------
def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun-spawn`` and ``--rerun-connect [URL]`` (one or the other) to a command
    that records; the ``.rrd`` files it writes are written as before."""
    group = parser.add_argument_group("live Rerun viewer (beside the .rrd files)")
    live = group.add_mutually_exclusive_group()
    live.add_argument(
        "--rerun-spawn",
        action="store_true",
        help="start a Rerun viewer and stream the recordings to it as they run",
    )
    live.add_argument(
        "--rerun-connect",
        nargs="?",
        const=DEFAULT_VIEWER_URL,
        default=None,
        metavar="URL",
        help="stream the recordings to a running viewer (`rerun` started by hand; default "
        f"URL {DEFAULT_VIEWER_URL})",
    )


def recorder_factory(args: argparse.Namespace | None = None) -> Callable[..., Recorder]:
    """:class:`Recorder` with the live sink that :func:`add_rerun_arguments`'s flags ask for
    (same arguments as ``Recorder``); plain ``Recorder`` for ``None`` or no flag."""
    spawn = bool(getattr(args, "rerun_spawn", False))
    connect = getattr(args, "rerun_connect", None)
    if not spawn and connect is None:
        return Recorder
    return functools.partial(Recorder, spawn=spawn, connect=connect)
