"""The `fcra` command line: sub-commands wire up and write what they promise."""

from __future__ import annotations

import csv
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rrd_readback import read_scalars
from without_torch import run_without_torch

from fcra_sim import cli, datasets
from fcra_sim.cli import COMMAND_MODULES, build_parser, main


def test_every_command_module_registers_its_command_with_help(capsys):
    """Each module of fcra_sim/cli is wired in, adds one sub-command with a help line whose
    ``func`` is its own, and that command's ``--help`` prints its usage."""
    modules = {m.name for m in pkgutil.iter_modules(cli.__path__, "fcra_sim.cli.")}
    assert set(COMMAND_MODULES) == modules - {"fcra_sim.cli.__main__"}
    action = build_parser()._subparsers._group_actions[0]
    helps = {choice.dest: choice.help for choice in action._choices_actions}
    assert set(helps) == set(action.choices) and all(helps.values())
    owners = {name: sub.get_default("func").__module__ for name, sub in action.choices.items()}
    assert sorted(owners.values()) == sorted(COMMAND_MODULES)
    for name in action.choices:
        with pytest.raises(SystemExit) as done:
            main([name, "--help"])
        assert done.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: fcra {name} ")


FCRA_MODULES = """
import contextlib, io, json, sys
from fcra_sim.cli import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
    main(sys.argv[1:])
print(json.dumps(sorted(sys.modules)))
"""
"""``fcra ARGV`` in this interpreter; prints the names of the modules it imported (JSON)."""


def fcra_modules(*argv: str) -> set[str]:
    """The modules a fresh interpreter has imported after ``fcra ARGV``."""
    done = subprocess.run([sys.executable, "-c", FCRA_MODULES, *argv], capture_output=True,
                          text=True, check=True, timeout=120)  # fmt: skip
    return set(json.loads(done.stdout.splitlines()[-1]))


def test_fcra_imports_only_the_module_of_the_command_it_runs():
    """`fcra --help` lists every command with the help line its own parser has, read from the
    docstrings: it imports no command module, nor MuJoCo or SciPy; `fcra report --help`
    imports the report module and no other command's."""

    def helps(parser) -> dict[str, str]:
        return {c.dest: c.help for c in parser._subparsers._group_actions[0]._choices_actions}

    assert helps(build_parser(())) == helps(build_parser())
    listed = fcra_modules("--help")
    assert not listed & {*COMMAND_MODULES, "mujoco", "scipy"}, sorted(listed)
    report = fcra_modules("report", "--help")
    assert report & set(COMMAND_MODULES) == {"fcra_sim.cli.report"}


def test_collect_from_the_can_arm_writes_a_dataset(tmp_path):
    code = main(
        ["collect", "--arm", "can", "--payloads", "0.5", "--samples", "80", "--quiet",
         "--out", str(tmp_path)]
    )  # fmt: skip
    assert code == 0
    ds = datasets.load(tmp_path / "load_0.50kg.npz")
    assert ds.u.shape == (80, 9) and ds.y.shape == (80, 6)
    assert ds.meta["source"] == "can" and ds.payload == 0.5
    assert np.all(np.isfinite(ds.y))
    # a second run does not overwrite silently
    assert main(["collect", "--arm", "can", "--payloads", "0.5", "--samples", "80",
                 "--quiet", "--out", str(tmp_path)]) == 1  # fmt: skip


def test_collect_from_the_can_arm_needs_one_payload(tmp_path, capsys):
    code = main(["collect", "--arm", "can", "--payloads", "0", "1", "--out", str(tmp_path)])
    assert code == 1
    assert "exactly one --payloads" in capsys.readouterr().err


def test_tune_pid_then_run_pid(tmp_path):
    data = tmp_path / "data"
    assert main(["collect", "--payloads", "1.0", "--samples", "2500", "--jobs", "1",
                 "--quiet", "--out", str(data)]) == 0  # fmt: skip
    gains = tmp_path / "pid.json"
    assert main(["tune-pid", "--data", str(data), "--evaluations", "14",
                 "--out", str(gains)]) == 0  # fmt: skip
    saved = json.loads(gains.read_text())
    assert np.array(saved["joint_to_motor"]).shape == (9, 6)
    out = tmp_path / "run"
    assert main(["run", "--controller", "pid", "--pid-gains", str(gains), "--task", "five",
                 "--payload", "1.0", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["metrics"]["mae_deg"] < 1.0
    assert report["steps"] == 1000


@pytest.mark.parametrize("controller", ["ddmpc", "ddmpc-all"])
def test_run_ddmpc_on_collected_data(tmp_path, controller):
    data = tmp_path / "data"
    assert main(["collect", "--payloads", "0", "1", "--samples", "3000", "--jobs", "1",
                 "--quiet", "--out", str(data)]) == 0  # fmt: skip
    out = tmp_path / "run"
    rrd = tmp_path / "run.rrd"
    assert main(["run", "--controller", controller, "--data", str(data), "--payload", "0.9",
                 "--task", "es-ee", "--out", str(out), "--rerun", str(rrd)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["metrics"]["failed_solves"] == 0
    assert report["metrics"]["final_error_deg"] < 1.0
    steps, y = read_scalars(rrd, "/joints/beta_1/y")  # the run, step by step
    np.testing.assert_array_equal(steps, np.arange(report["steps"]))
    assert np.isfinite(y).all()
    if controller == "ddmpc":
        assert report["selected_load_kg"] == 1.0


def test_train_then_run_ddmpc_with_the_inverse_mlps(tmp_path):
    data, models = tmp_path / "data", tmp_path / "mlp"
    assert main(["collect", "--payloads", "0", "1", "--samples", "3000", "--jobs", "1",
                 "--quiet", "--out", str(data)]) == 0  # fmt: skip
    assert main(["train", "--data", str(data), "--out", str(models), "--epochs", "3"]) == 0
    table = json.loads((models / "train.json").read_text())
    assert len(table) > 0
    out = tmp_path / "run"
    assert main(["run", "--controller", "ddmpc", "--data", str(data), "--models", str(models),
                 "--payload", "0.9", "--task", "five", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["selected_load_kg"] == 1.0
    assert report["metrics"]["failed_solves"] == 0
    assert report["metrics"]["mae_deg"] < 2.0


@pytest.mark.parametrize("command", ["demo", "reproduce"])
def test_data_of_another_twin_are_refused_by_name(tmp_path, capsys, command: str):
    """demo and reproduce collect into OUT/data; a file there from another twin model is an
    error that names the file and --overwrite, and nothing is touched."""
    from fcra_sim.datasets.collection import collect_payloads

    data = tmp_path / "out" / "data"
    samples = 2500 if command == "demo" else 6000  # the command's own sample count
    collect_payloads([0.0], samples, data, jobs=1, show_progress=False)
    path = data / "load_0.00kg.npz"
    old = datasets.load(path)
    old.meta["model"] = "0123456789abcdef"  # as if made by a twin whose MJCF differs
    datasets.save(old, path)
    before = path.read_bytes()
    extra = ["--samples", str(samples)] if command == "demo" else ["--quick"]
    assert main([command, "--out", str(tmp_path / "out"), "--jobs", "1", *extra]) == 1
    err = capsys.readouterr().err
    assert f"fcra {command}: error: {path} was made with other settings: model: file has" in err
    assert "--overwrite" in err
    assert path.read_bytes() == before


def test_demo_runs_the_story_and_fills_the_readme_without_torch(tmp_path):
    """`fcra demo` as the core install runs it (torch cannot be imported): collection, PID
    tuning, the DDMPC runs, the table, the JSON and the figure."""
    from fcra_sim.cli.demo import README_BEGIN, README_END

    readme = tmp_path / "README.md"
    readme.write_text(f"# demo\n{README_BEGIN}\nold table\n{README_END}\n")
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--samples", "2500", "--payloads", "1.25",
            "--pid-evaluations", "1", "--jobs", "1", "--quiet",
            "--readme", str(readme)]  # fmt: skip
    done = run_without_torch(f"from fcra_sim.cli import main; raise SystemExit(main({argv!r}))")
    report = json.loads((out / "demo.json").read_text())
    assert report["command"] == (  # what reruns it: every option that made the results
        "fcra demo --out demo --samples 2500 --payloads 1.25 --seed 0 --tasks five "
        "--pid-evaluations 1 --jobs 1"
    )
    assert report["controllers"] == ["ddmpc-online", "pid-nominal", "pid-range", "pid-scheduled"]
    assert {c["load"] for c in report["cells"]} == {"1.25", "0->2"}
    online = [c for c in report["cells"] if c["controller"] == "ddmpc-online"]
    assert all(c["failure"] is None and c["mae_deg"] < 2.0 for c in online)
    assert (out / "demo.png").read_bytes().startswith(b"\x89PNG")
    table = (out / "demo.md").read_text()
    assert "| ddmpc-online |" in table and table in readme.read_text()
    assert "old table" not in readme.read_text()
    assert "| pid-range |" in done.stdout


def test_run_repeatability_reports_table_iii_from_the_encoders(tmp_path, capsys):
    """`--task repeatability`: P1..P5 per cycle, Table III from the forward kinematics of the
    measured joint angles (the paper's way) and, on the twin, from its end effector; the two
    agree to the encoders' noise."""
    data = tmp_path / "data"
    assert main(["collect", "--payloads", "1.0", "--samples", "3000", "--jobs", "1",
                 "--quiet", "--out", str(data)]) == 0  # fmt: skip
    out = tmp_path / "run"
    assert main(["run", "--data", str(data), "--task", "repeatability", "--cycles", "1",
                 "--out", str(out)]) == 2  # fmt: skip
    assert "--cycles must be >= 2" in capsys.readouterr().err
    assert main(["run", "--data", str(data), "--task", "repeatability", "--cycles", "3",
                 "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert report["steps"] == 3 * 5 * 200  # 2 s moves and 2 s dwells at 50 Hz
    tables = report["repeatability_mm"]
    assert set(tables) == {"encoders", "end_effector"}
    enc, true = tables["encoders"], tables["end_effector"]
    assert np.array(enc["reached_mm"]).shape == (3, 5, 3) and len(enc["per_cycle_mm"]) == 3
    assert 0 < enc["average"]["mean"] < 2.0
    # the same positions through the kinematics, off by the encoders' noise (0.01 deg on
    # each of 6 joints, up to 0.4 m from the tip: about 0.1 mm rms)
    gap = np.linalg.norm(np.array(enc["reached_mm"]) - np.array(true["reached_mm"]), axis=2)
    assert np.sqrt(np.mean(gap**2)) < 0.25 and gap.max() < 0.5
    assert (out / "repeatability.png").read_bytes().startswith(b"\x89PNG")
    assert "forward kinematics of the joint encoders" in capsys.readouterr().out


# -- a first run, and your own controller and trajectory, as a user types them --------------
ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_CONTROLLER = f"{ROOT / 'examples' / 'joint_p_controller.py'}:make"
EXAMPLE_TASK = str(ROOT / "examples" / "circle.csv")


def fcra(cwd: Path, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``fcra ARGV`` in a fresh process in ``cwd`` (a folder without data or models: a fresh
    clone's state); it never prints a traceback or a numpy repr."""
    done = subprocess.run(
        [sys.executable, "-m", "fcra_sim.cli", *argv], cwd=cwd, capture_output=True,
        text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    text = done.stdout + done.stderr
    assert "Traceback" not in text and "np.float" not in text and "np.int" not in text, text
    return done


def test_own_controller_on_own_trajectory_without_any_data(tmp_path):
    done = fcra(tmp_path, "run", "--controller", EXAMPLE_CONTROLLER, "--task", EXAMPLE_TASK,
                "--out", "out")  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "no such dataset folder; the plug-in gets no datasets" in done.stdout
    report = json.loads((tmp_path / "out" / "run.json").read_text())
    m = report["metrics"]
    assert report["steps"] == 200 + 400  # 3 s + 1 s approach, then the 8 s circle at 50 Hz
    assert m["tool_rmse_mm"] < 5.0 and m["mae_deg"] < 1.0  # 2.1 mm / 0.35 deg when written
    assert m["settling_s_max"] is None and m["step_ms_p99"] >= m["step_ms_p50"] > 0
    assert "tool_rmse_mm" in done.stdout and "settling_s_max         n/a" in done.stdout


def test_a_first_run_says_what_to_do(tmp_path, monkeypatch, capsys):
    """No data, no gains tuned: every command says which command makes what it lacks, and
    `fcra run --controller pid` runs on the gains shipped with the package."""
    monkeypatch.chdir(tmp_path)
    for argv in (["run", "--task", "five"], ["compare", "--quick"], ["tune-pid"]):
        assert main(argv) == 2, argv
        said = "".join(capsys.readouterr())
        assert "data/loads: no such dataset folder" in said
        assert "`fcra collect --out data/loads`" in said
    done = fcra(tmp_path, "run", "--controller", "pid", "--task", "five", "--out", "pid")
    assert done.returncode == 0, done.stderr
    assert "the package's defaults" in done.stdout and "warning" not in done.stdout
    assert json.loads((tmp_path / "pid" / "run.json").read_text())["metrics"]["mae_deg"] < 1.5
    arm = tmp_path / "arm.toml"
    arm.write_text("[arm]\ncable_pretension = 90.0\n")
    argv = ["run", "--controller", "pid", "--task", "five", "--arm-config", str(arm)]
    assert main([*argv, "--out", "pid2"]) == 0
    said = capsys.readouterr().out
    assert "tuned on another arm" in said and "cable_pretension" in said


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "bad.csv"], "bad.csv: row 2 (line 3), t = 0 s does not increase"),
        (["--task", "far.csv"], "far.csv: row 2, t = 1 s, (x, y, z) = (600, 0, -45) mm"),
        (["--task", "spiral"], "unknown task 'spiral'"),
        (["--controller", "no_such_module:make"], "cannot import 'no_such_module'"),
    ],
)
def test_bad_tasks_and_controllers_are_named_not_raised(tmp_path, monkeypatch, capsys, argv,
                                                       message):  # fmt: skip
    (tmp_path / "bad.csv").write_text("t,x,y,z\n0,375,0,-45\n0,375,10,-45\n")
    (tmp_path / "far.csv").write_text("t,x,y,z\n0,375,0,-45\n1,600,0,-45\n")
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--controller", EXAMPLE_CONTROLLER, *argv]) == 2
    assert message in capsys.readouterr().err


def test_compare_with_a_plugin_and_a_trajectory_resumes_and_reports(tmp_path, monkeypatch,
                                                                    capsys):  # fmt: skip
    assert main(["collect", "--payloads", "1.0", "--samples", "2500", "--jobs", "1",
                 "--quiet", "--out", str(tmp_path / "data")]) == 0  # fmt: skip
    argv = ["compare", "--data", "data", "--out", "cmp", "--payloads", "1", "--seeds", "0",
            "--no-load-changes", "--jobs", "1", "--quiet", "--tasks", EXAMPLE_TASK, "five",
            "--controllers", "ddmpc-1kg", EXAMPLE_CONTROLLER]  # fmt: skip
    done = fcra(tmp_path, *argv)
    assert done.returncode == 0, done.stderr
    assert "4 cells run" in done.stdout and "| examples/" not in done.stdout
    rows = list(csv.DictReader((tmp_path / "cmp" / "compare.csv").open()))
    assert len(rows) == 4 and {r["controller"] for r in rows} == {"ddmpc-1kg", EXAMPLE_CONTROLLER}
    five = [r for r in rows if r["task"] == "five"]
    assert all(float(r["settling_s_max"] or "nan") > 0 or r["unsettled_moves"] for r in five)
    assert all(r["settling_s_max"] == "" for r in rows if r["task"] == EXAMPLE_TASK)  # n/a
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    assert "0 cells run" in capsys.readouterr().out  # resumed
    assert main(["compare", "--data", "data", "--out", "cmp", "--payloads", "1", "--seeds", "0",
                 "--no-load-changes", "--tasks", EXAMPLE_TASK, "five", "--controllers",
                 "ddmpc-1kg", "--report-only"]) == 0  # fmt: skip
    report = capsys.readouterr().out
    assert f"| {EXAMPLE_CONTROLLER} |" in report  # a plug-in's cells, not named, kept
    assert "(4 runs:" in report and "incomplete" not in report


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--controllers", "no_such_module:make"], "cannot import 'no_such_module'"),
        (["--tasks", "five", "spiral"], "unknown task 'spiral'"),
    ],
)
def test_demo_refuses_a_bad_plugin_or_task_before_collecting(tmp_path, capsys, argv, message):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()  # nothing collected
