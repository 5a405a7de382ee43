"""The docs' generated blocks: every block in README.md and docs/*.md equals what `fcra report
--docs` renders from benchmarks/results/*.json, so a number edited by hand fails CI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcra_sim.cli import compare as cli_compare
from fcra_sim.cli import demo as cli_demo
from fcra_sim.cli import main
from fcra_sim.experiments import docs_report, report
from fcra_sim.experiments.paper import PAPER
from fcra_sim.experiments.reproduce import EXPERIMENTS

ROOT = Path(__file__).resolve().parents[1]


def test_every_generated_block_matches_its_results_json():
    assert docs_report.differences(ROOT) == []
    blocks = {n for p in docs_report.doc_files(ROOT) for n, _, _ in docs_report.blocks_in(
        p.read_text(), p)}  # fmt: skip
    assert {"demo", "performance", "rl", "calibration", "soak"} <= blocks


def test_results_json_of_the_blocks_is_tracked_in_git():
    import subprocess

    tracked = subprocess.run(
        ["git", "ls-files", docs_report.RESULTS.as_posix()], cwd=ROOT, capture_output=True,
        text=True, check=True,
    ).stdout.split()  # fmt: skip
    used = {
        f"{docs_report.RESULTS.as_posix()}/{source}"
        for p in docs_report.doc_files(ROOT)
        for name, _, _ in docs_report.blocks_in(p.read_text(), p)
        for source in docs_report.BLOCKS[name].sources
    }
    assert used <= set(tracked), used - set(tracked)


def test_the_commands_write_the_generators_markers():
    assert cli_demo.README_BEGIN == docs_report.begin_marker("demo")
    assert cli_demo.README_END == docs_report.end_marker("demo")
    assert cli_compare.README_BEGIN == docs_report.begin_marker("compare")
    assert cli_compare.README_END == docs_report.end_marker("compare")


def _repo(tmp_path: Path, names: tuple[str, ...] = ("soak", "calibration")) -> Path:
    """A repository with a README holding the blocks ``names`` and their results JSON."""
    results = tmp_path / docs_report.RESULTS
    results.mkdir(parents=True)
    for name in names:
        for source in docs_report.BLOCKS[name].sources:
            shutil.copy(ROOT / docs_report.RESULTS / source, results / source)
    body = "".join(
        f"text\n{docs_report.begin_marker(n)}\nstale table\n{docs_report.end_marker(n)}\n"
        for n in names
    )
    (tmp_path / "README.md").write_text(f"# handbook\n{body}tail\n")
    assert docs_report.update(tmp_path) == [tmp_path / "README.md"]
    return tmp_path


def test_soak_block_quotes_the_json(tmp_path):
    repo = _repo(tmp_path)
    text = (repo / "README.md").read_text()
    soak = json.loads((ROOT / docs_report.RESULTS / "soak.json").read_text())["summary"]
    assert f"**{soak['max_stop_overrun_deg']:.2f} deg**" in text
    assert f"Diverged: **{soak['diverged']}**" in text
    assert "stale table" not in text and text.startswith("# handbook\n") and text.endswith("tail\n")
    assert docs_report.differences(repo) == []


def test_reproduce_block_is_the_text_of_the_runs_report(tmp_path):
    """The block renders from a results.json as `fcra reproduce` writes it: the line of how
    it was made, then the summary, solve-time and tracking tables of its REPORT.md."""
    repo = _repo(tmp_path, ("reproduce",))
    text = (repo / "README.md").read_text()
    res = json.loads((ROOT / docs_report.RESULTS / "reproduce.json").read_text())
    assert {"command", "machine", "scale", "seconds", "probe", *EXPERIMENTS} <= set(res)
    pieces = [report.measured(res), report.summary(res)]
    pieces += [report.solve_time(res["solve_time_ms"]), report.tracking(res["tracking_deg"])]
    start = text.index(docs_report.begin_marker("reproduce"))
    at = [text.index(p, start) for p in pieces]  # each whole, in this order
    assert at == sorted(at) and at[0] == start + len(docs_report.begin_marker("reproduce")) + 1
    m, scale = res["machine"], res["scale"]
    assert f"Measured with `{res['command']}` ({m['cpu_model']}, {m['cpus']} cores): " in text
    paper = PAPER["samples_per_load"], PAPER["repeatability_cycles"]
    assert ("a quick run" in text) != ((scale["samples"], scale["cycles"]) == paper)
    assert f"{scale['samples']} samples, {scale['cycles']} repeatability cycles" in text
    tr = res["tracking_deg"]
    average = [f"**{tr[n]['mean']:.3f}**" for n in ("pid", "pid_grid", "ddmpc")]
    paper_avg = [f"{PAPER['tracking_deg'][n]:.3f}" for n in ("pid_mean", "ddmpc_mean")]
    assert f"| **Average** | {' | '.join(average + paper_avg)} |" in text
    assert docs_report.differences(repo) == []
    path = repo / docs_report.RESULTS / "reproduce.json"
    path.write_text(json.dumps(res | {"command": "fcra reproduce --out /tmp/repro_quick"}))
    with pytest.raises(docs_report.DocsError, match=r"reproduce\.json: names the machine path"):
        docs_report.differences(repo)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_a_number_edited_by_hand_is_named(tmp_path_factory, data):
    repo = _repo(tmp_path_factory.mktemp("repo"))
    readme = repo / "README.md"
    text = readme.read_text()
    blocks = docs_report.blocks_in(text, readme)
    name, start, end = data.draw(st.sampled_from(blocks))
    lines = text.splitlines(keepends=True)
    inside = "".join(lines[start + 1 : end])
    offset = len("".join(lines[: start + 1]))
    digits = [i for i, ch in enumerate(inside) if ch.isdigit()]
    i = data.draw(st.sampled_from(digits))
    new = data.draw(st.sampled_from([d for d in "0123456789" if d != inside[i]]))
    readme.write_text(text[: offset + i] + new + text[offset + i + 1 :])
    (message,) = docs_report.differences(repo)
    assert message.startswith(f"README.md:{start + 1}: block {name!r} differs")
    assert "fcra report --docs" in message
    assert main(["report", "--docs", "--check", "--root", str(repo)]) == 1
    assert main(["report", "--docs", "--root", str(repo)]) == 0
    assert readme.read_text() == text


def test_machine_paths_in_a_results_json_are_refused(tmp_path):
    repo = _repo(tmp_path, ("compare",))
    path = repo / docs_report.RESULTS / "compare.json"
    doc = json.loads(path.read_text())
    path.write_text(json.dumps(doc | {"command": "fcra compare --out /work/campaign/full9"}))
    with pytest.raises(docs_report.DocsError, match=r"compare\.json: names the machine "
                       r"path '/work/campaign/full9'"):  # fmt: skip
        docs_report.differences(repo)
    with pytest.raises(docs_report.DocsError, match="outside"):
        docs_report.repo_path(Path("/elsewhere/out"), repo)
    assert docs_report.repo_path(repo / "out" / "demo", repo) == "out/demo"


def test_malformed_blocks_are_named(tmp_path):
    readme = tmp_path / "README.md"
    cases = {
        f"{docs_report.begin_marker('soak')}\nx\n": "block 'soak' has no <!-- soak:end -->",
        "<!-- nosuch:begin (generated by fcra report --docs) -->\n<!-- nosuch:end -->\n":
            "unknown block 'nosuch'",
        f"{docs_report.begin_marker('soak')}\n{docs_report.end_marker('rl')}\n":
            "'rl' ends block 'soak'",
    }  # fmt: skip
    for text, message in cases.items():
        readme.write_text(text)
        with pytest.raises(docs_report.DocsError, match=f"README.md:1: .*{message}|{message}"):
            docs_report.differences(tmp_path)
    readme.write_text(f"{docs_report.begin_marker('soak')}\nx\n{docs_report.end_marker('soak')}\n")
    with pytest.raises(docs_report.DocsError, match=r"soak\.json: results file .* not found"):
        docs_report.differences(tmp_path)
    assert main(["report", "--docs", "--check", "--root", str(tmp_path)]) == 2
