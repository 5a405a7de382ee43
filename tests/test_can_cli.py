"""`fcra run --arm can`: an arm error ends the command with a message, not a traceback."""

from __future__ import annotations

from test_can_arm import bench_config

import fcra_sim.hardware.arms
from fcra_sim.cli import main
from fcra_sim.hardware.can_arm import CanArm


def test_run_on_a_bus_without_drives_exits_with_the_reason(tmp_path, monkeypatch, capsys):
    gains = tmp_path / "pid.json"
    gains.write_text("{}")  # read only once the arm is connected
    made = {}

    def make_arm(kind, config_path, **options):
        made.update(options)
        return CanArm(bench_config(), dry_run=options["dry_run"])  # nobody on this channel

    monkeypatch.setattr(fcra_sim.hardware.arms, "make_arm", make_arm)  # what arm_from_args calls
    code = main(["run", "--arm", "can", "--controller", "pid", "--pid-gains", str(gains),
                 "--dry-run", "--reset-faults", "--out", str(tmp_path / "out")])  # fmt: skip
    assert code == 1
    err = capsys.readouterr().err
    assert "fcra run: error: CanArm: drive node 1 (motor 0) does not answer SDO" in err
    assert "the drives were stopped" in err
    assert made["dry_run"] and made["reset_faults"]
    assert not (tmp_path / "out" / "run.json").exists()


def test_dry_run_is_for_the_can_arm(tmp_path, capsys):
    gains = tmp_path / "pid.json"
    gains.write_text("{}")
    code = main(["run", "--arm", "sim", "--controller", "pid", "--pid-gains", str(gains),
                 "--dry-run"])  # fmt: skip
    assert code == 2
    assert "--dry-run and --reset-faults are for --arm can" in capsys.readouterr().err


def test_collect_dry_run_reads_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "data"
    code = main(["collect", "--arm", "can", "--dry-run", "--payloads", "0", "--samples", "10",
                 "--quiet", "--out", str(out)])  # fmt: skip
    assert code == 0
    assert "dry run: 10 samples read, drives left disabled, nothing written" in (
        capsys.readouterr().out
    )
    assert not out.exists()
