"""The benchmarks page generator: the committed page is what the committed results give, a changed number makes
``--check`` fail until the page is regenerated, and a result without its command is refused."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import report

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def copy(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the committed results and a page generated from it, both under ``tmp_path``."""
    results, page = tmp_path / "results", tmp_path / "docs" / "benchmarks.md"
    shutil.copytree(report.RESULTS, results)
    assert report.main(["--results", str(results), "--page", str(page)]) == 0
    return results, page


def check(results: Path, page: Path) -> int:
    return report.main(["--check", "--results", str(results), "--page", str(page)])


def test_committed_page_is_what_the_committed_results_give(capsys: pytest.CaptureFixture[str]) -> None:
    assert report.main(["--check"]) == 0, capsys.readouterr().err
    assert report.PAGE.read_text() == report.render(report.load_results(report.RESULTS))


def test_every_committed_result_is_on_the_page() -> None:
    res = report.load_results(report.RESULTS)
    page = report.render(res)
    assert "## Other results files" not in page
    assert res.inputs == {"phrasings-heldout.json", "phrasings-operators-tune.json", "phrasings-operators-heldout.json",
                          "phrasings-operators-heldout-objects.json"}
    for name in res.files:
        assert f"`{name}`" in page, name


def test_a_changed_number_fails_the_check_until_the_page_is_regenerated(
        copy: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    results, page = copy
    assert check(results, page) == 0
    path = results / "detect-embedded-both.json"
    data = json.loads(path.read_text())
    assert "| `detect-embedded-both.json` | embedded | ours | 20 / 334 | 0.979 (" in page.read_text()
    data["results"][0]["grounding_top1"] = 0.5
    path.write_text(json.dumps(data, indent=2) + "\n")
    capsys.readouterr()

    assert check(results, page) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "is stale: line" in err and "0.979 (" in err and "0.500 (" in err
    assert f"python -m benchmarks.report --results {results} --page {page}" in err

    assert report.main(["--results", str(results), "--page", str(page)]) == 0
    assert check(results, page) == 0
    assert "| `detect-embedded-both.json` | embedded | ours | 20 / 334 | 0.500 (" in page.read_text()


def test_a_hand_edit_of_the_page_fails_the_check(copy: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    results, page = copy
    page.write_text(page.read_text().replace("| 0.975 ± 0.010 |", "| 0.980 ± 0.010 |", 1))
    assert check(results, page) == 1
    assert "0.980 ± 0.010" in capsys.readouterr().err
    page.unlink()
    assert check(results, page) == 1
    assert "does not exist" in capsys.readouterr().err


def test_a_result_without_a_command_is_an_error(copy: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    results, page = copy
    before = page.read_text()
    path = results / "kill9.json"
    data = json.loads(path.read_text())
    del data["command"]
    path.write_text(json.dumps(data))
    capsys.readouterr()
    assert check(results, page) == 2
    assert 'no "command" key in kill9.json' in capsys.readouterr().err
    assert report.main(["--results", str(results), "--page", str(page)]) == 2
    assert page.read_text() == before  # nothing written


def test_inputs_need_no_command_and_unknown_results_are_listed(copy: tuple[Path, Path]) -> None:
    results, page = copy
    assert "command" not in json.loads((results / "phrasings-heldout.json").read_text())
    (results / "new-benchmark.json").write_text(json.dumps({"command": "python -m benchmarks.new", "cpu_count": 2}))
    assert check(results, page) == 1
    assert report.main(["--results", str(results), "--page", str(page)]) == 0
    text = page.read_text()
    assert "## Other results files" in text
    assert "- `new-benchmark.json`: `python -m benchmarks.new`; load average not recorded, 2 CPUs." in text


def test_formatting_is_fixed() -> None:
    values = (None, True, 3, 12345, 0.97904, "text")
    assert [report.num(x) for x in values] == ["–", "yes", "3", "12,345", "0.979", "text"]
    assert [report.ms(x) for x in (0.7658, 79.13, 11748.2)] == ["0.8", "79", "11,748"]
    assert report.counts({"nothing_grasped": 2, "a": 2, "slipped_on_lift": 5}) == (
        "slipped on lift 5, a 2, nothing grasped 2")
    assert report.load({"load_average_start": [0.61, 2.0, 2.39], "cpu_count": 2}) == (
        "load average (1 / 5 / 15 min) at start 0.61 / 2.00 / 2.39, 2 CPUs")


def test_help_and_no_heavy_imports() -> None:
    code = ("import sys, benchmarks.report; heavy = {'torch', 'pybullet', 'viser', 'numpy'} & set(sys.modules); "
            "assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)
    out = subprocess.run([sys.executable, "-m", "benchmarks.report", "--help"], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    assert "--check" in out and "--results" in out and "--page" in out and "docs/benchmarks.md" in out
