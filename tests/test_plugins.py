"""Controllers as plug-ins: references resolve (module, file, entry point) or fail by name; the
example controller tracks on the twin; a campaign with a plug-in beside a built-in runs on the
process backend, resumes in seconds, reruns the plug-in's cells when its source changes, and
reports them with --report-only; on Ray too."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fcra_sim import datasets
from fcra_sim.config import ArmConfig
from fcra_sim.control import plugins
from fcra_sim.control.episode import episode
from fcra_sim.control.tasks import task_reference
from fcra_sim.datasets.collection import collect_payloads
from fcra_sim.experiments import compare as cp
from fcra_sim.experiments import compare_spec
from fcra_sim.twin.sim_arm import SimArm

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "joint_p_controller.py"
CONTROLLER = '''
import numpy as np
from fcra_sim.loop import StepInfo


class Hold:
    """Commands zero: the arm holds where it is (a controller whose numbers are known)."""

    horizon = 2

    def __init__(self, ctx):
        self.ctx = ctx

    def reset(self, obs):
        pass

    def act(self, obs, u_last, y_ref, y_ter):
        assert y_ref.shape == (self.horizon, self.ctx.n_joints)
        return StepInfo(u=np.zeros(self.ctx.n_motors))


def make(ctx):
    return Hold(ctx)


class Nested:
    make = staticmethod(make)


not_callable = 3
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    (tmp_path / "my_ctrl.py").write_text(CONTROLLER)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "my_ctrl", raising=False)
    yield tmp_path
    sys.modules.pop("my_ctrl", None)


def test_references_resolve_by_module_file_and_attribute(plugin_dir):
    by_module = plugins.resolve("my_ctrl:make")  # the current folder is on the import path
    by_file = plugins.resolve(f"{plugin_dir / 'my_ctrl.py'}:Nested.make")
    assert by_module.__module__ == "my_ctrl" and callable(by_file)
    # a loose module travels by its file (a Ray task's folder is not this one)
    assert plugins.reference_of(by_module) == f"{plugin_dir / 'my_ctrl.py'}:make"
    assert plugins.reference_of(np.linalg.norm) == "numpy.linalg:norm"
    assert plugins.reference_of(by_file) == f"{plugin_dir / 'my_ctrl.py'}:make"
    assert plugins.reference_of(lambda ctx: None) is None
    assert plugins.sources(by_module) == (["my_ctrl"], [], None)
    assert plugins.sources(by_file)[1] == [plugin_dir / "my_ctrl.py"]
    assert plugins.is_reference("my_ctrl:make") and not plugins.is_reference("pid")


@pytest.mark.parametrize(
    ("reference", "match"),
    [
        ("no_such_module:make", "cannot import 'no_such_module'"),
        ("my_ctrl:missing", "has no attribute 'missing'"),
        ("my_ctrl:not_callable", "3 is not callable"),
        ("nowhere.py:make", "no such file"),
        ("mine", "no installed entry point of group 'fcra_sim.controllers'"),
        ("my_ctrl:", "expected module:factory"),
    ],
)
def test_bad_references_are_named(plugin_dir, reference, match):
    with pytest.raises(plugins.PluginError, match=match):
        plugins.resolve(reference)


def test_an_installed_entry_point_is_a_name(tmp_path, monkeypatch):
    (tmp_path / "ep_ctrl.py").write_text(CONTROLLER)
    info = tmp_path / "ep_ctrl-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-ctrl\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[fcra_sim.controllers]\nhold = ep_ctrl:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "hold" in plugins.entry_points() and plugins.is_reference("hold")
    assert plugins.resolve("hold").__module__ == "ep_ctrl"


def test_the_example_controller_tracks_five_on_the_twin():
    cfg = ArmConfig()
    make = plugins.resolve(f"{EXAMPLE}:make")
    result = episode(
        SimArm(cfg, payload=1.0, seed=0),
        lambda arm: make(plugins.ControllerContext.of(arm, cfg, payload=1.0, seed=0)),
        lambda start: task_reference("five", cfg, start),
    )
    m = result.metrics()
    assert m["mae_deg"] < 0.6 and m["final_error_deg"] < 1.0  # 0.44 / 0.34 deg when written
    assert np.all(np.abs(result.u) <= cfg.motor_max_velocity)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    collect_payloads((0.0,), 2500, folder, jobs=1, show_progress=False, log=lambda _: None)
    return datasets.load_all(folder)


SPEC = cp.Spec(payloads=(0.5,), seeds=(0,), tasks=("five",), load_changes=(),
               controllers=("ddmpc-0kg",), controllers_pid=())  # fmt: skip


def test_a_plugin_campaign_resumes_in_seconds_and_reports_every_cell(data, tmp_path):
    plugin = tmp_path / "hold_ctrl.py"
    plugin.write_text(CONTROLLER)
    ref = f"{plugin}:make"
    spec = compare_spec.with_options(SPEC, controllers=("ddmpc-0kg", ref))
    backend = {"workers": 2}  # the spawned pool, loading the plug-in by its file
    camp = cp.compare(spec, data, tmp_path / "out", backend=backend, progress=False)
    assert camp.controllers == ("ddmpc-0kg", ref)
    assert len(camp.records) == camp.timing["cells_expected"] == camp.timing["cells_run"] == 2
    hold = [r for r in camp.records if r["controller"] == ref]
    for r in hold:  # zero commands: the arm rests where it started, so the error is the task's
        assert r["failure"] is None and r["velocity_limit_share"] == 0.0
        assert r["mae_deg"] > 1.0 and r["step_ms_p50"] < 1.0
    start = time.perf_counter()
    again = cp.compare(spec, data, tmp_path / "out", backend=backend, progress=False)
    assert again.timing["cells_run"] == 0 and time.perf_counter() - start < 30.0
    assert [r["key"] for r in again.records] == [r["key"] for r in camp.records]
    # report-only, not told about the plug-in: its cells are reported, none counted stale
    report = cp.compare(SPEC, data, tmp_path / "out", run_cells=False, progress=False)
    assert set(report.controllers) == {"ddmpc-0kg", ref} and len(report.records) == 2
    assert report.timing["cells_stale"] == 0
    # an edit of the plug-in reruns its cells, not the built-in's
    plugin.write_text(CONTROLLER + "\n# edited\n")
    edited = cp.compare(spec, data, tmp_path / "out", backend={"workers": 1}, progress=False)
    assert edited.timing["cells_run"] == 1


def test_python_factories_run_beside_the_builtins_in_process(data, tmp_path):
    def make_hold(ctx):  # a closure: no reference a worker could load, so it runs here
        assert ctx.payload == 0.5 and len(ctx.datasets) == 1 and ctx.seed == 0
        return plugins.resolve(f"{EXAMPLE}:make")(ctx)

    camp = cp.compare(SPEC, data, tmp_path, controllers={"mine": make_hold}, progress=False,
                      backend={"workers": 1})  # fmt: skip
    (mine,) = [r for r in camp.records if r["controller"] == "mine"]
    assert mine["failure"] is None and mine["mae_deg"] < 1.0
    assert camp.timing["cells_expected"] == len(camp.records) == 2


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_plugin_cells_on_ray(data, tmp_path):
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=10**8)  # fmt: skip
    try:
        spec = compare_spec.with_options(SPEC, controllers=(f"{EXAMPLE}:make",))
        camp = cp.compare(spec, data, tmp_path, backend={"backend": "ray"}, progress=False)
    finally:
        ray.shutdown()
    (record,) = camp.records
    assert record["failure"] is None and record["mae_deg"] < 1.0
