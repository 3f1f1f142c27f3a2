"""``wsan trace verify``'s output and exit conventions: 0 verified, 1 a FAIL (with
``--strict``: a SKIP or an UNCHECKED too), 2 bad input, 3 not verified in full; the
summary line counts UNCHECKED; ``--json`` and ``--junit`` reports, the JUnit file
checked before the trace is read and written atomically, never over an input."""

from __future__ import annotations

import json
import os
import stat
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.conftest import run_main
from tests.test_outputs import FifoReader
from tests.test_verify import record_run
from wsan_nav.tools.provenance import version
from wsan_nav.tools.trace.exits import EXIT_MEANINGS


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A clean run's trace and scenario; one with a claim verify does not know (no
    FAIL, one UNCHECKED); one with a false claim (a FAIL)."""
    folder = tmp_path_factory.mktemp("report")
    trace, scenario = record_run(folder, 3, nodes=40)
    paths = {"trace": trace}
    unknown = json.loads(json.dumps(scenario))
    unknown["navigation"]["summary"]["energy\x01_j"] = 1.5  # a key XML cannot hold as it is
    false = json.loads(json.dumps(scenario))
    false["navigation"]["summary"]["zero_readings"] += 4
    for name, document in (("clean", scenario), ("unknown", unknown), ("false", false)):
        paths[name] = folder / f"{name}.json"
        paths[name].write_text(json.dumps(document))
    return paths


def _verify(files, scenario: str, *options, capsys):
    argv = ["trace", "verify", files["trace"], "--scenario", files[scenario], *options]
    return run_main(argv, capsys)


def test_the_exit_status_says_verified_failed_or_not_in_full(files, capsys):
    status, out, _ = _verify(files, "clean", capsys=capsys)
    assert status == 0 and out.splitlines()[-1].endswith("0 unchecked, 0 warnings, 0 failed")
    status, out, _ = _verify(files, "unknown", capsys=capsys)
    assert status == 3 and ", 1 unchecked, " in out.splitlines()[-1]
    assert "UNCHECKED  scenario claims accounted for" in out
    status, out, _ = _verify(files, "false", capsys=capsys)
    assert status == 1 and "FAIL  ADC readings as counted" in out


def test_strict_fails_on_a_skip_or_an_unchecked(files, capsys):
    status, out, _ = _verify(files, "clean", "--strict", capsys=capsys)
    assert status == 1 and "SKIP  frames fit the bitrate" in out  # a SKIP only
    assert _verify(files, "unknown", "--strict", capsys=capsys)[0] == 1


def test_json_gives_every_check_the_counts_and_what_the_exit_means(files, capsys):
    for scenario, expected in (("clean", 0), ("unknown", 3), ("false", 1)):
        status, out, _ = _verify(files, scenario, "--json", capsys=capsys)
        report = json.loads(out)  # one JSON object, nothing else on stdout
        assert status == expected == report["exit_status"]
        assert report["meaning"] == EXIT_MEANINGS[expected]
        assert report["version"] == version() and report["strict"] is False
        statuses = [check["status"] for check in report["checks"]]
        assert report["counts"] == {s: statuses.count(s) for s in report["counts"]}
        assert sum(report["counts"].values()) == len(statuses) > 30
        assert all(check["name"] and check["detail"] for check in report["checks"])
    status, out, _ = _verify(files, "clean", "--json", "--strict", capsys=capsys)
    assert status == json.loads(out)["exit_status"] == 1


def _junit(path: Path) -> tuple[ET.Element, list[ET.Element]]:
    root = ET.parse(path).getroot()  # a real parser: well-formed or it raises
    assert root.tag == "testsuites"
    [suite] = root.findall("testsuite")
    return suite, suite.findall("testcase")


@pytest.mark.parametrize("scenario", ["clean", "unknown", "false"])
def test_junit_has_a_testcase_per_check_failures_and_skips_with_reasons(
    files, scenario, tmp_path, capsys
):
    report = tmp_path / "verify.xml"
    status, out, _ = _verify(files, scenario, "--junit", report, "--json", capsys=capsys)
    checks = json.loads(out)["checks"]
    suite, cases = _junit(report)
    assert [case.get("name") for case in cases] == [check["name"] for check in checks]
    failed = skipped = 0
    for case, check in zip(cases, checks, strict=True):
        failure, skip = case.find("failure"), case.find("skipped")
        if check["status"] == "FAIL":
            failed += 1
            assert failure is not None and failure.text == check["detail"]
        elif check["status"] in ("SKIP", "UNCHECKED"):
            skipped += 1
            assert failure is None and skip.get("message").startswith(check["status"])
        else:
            assert failure is None and skip is None
    assert (suite.get("tests"), suite.get("failures"), suite.get("skipped")) == (
        str(len(checks)),
        str(failed),
        str(skipped),
    )
    assert (failed > 0) == (status == 1) and not list(tmp_path.glob("*.partial*"))
    if scenario == "unknown":  # the key's control character is escaped, not lost
        assert "energy\\x01_j" in ET.tostring(suite, encoding="unicode")


def test_strict_junit_counts_skips_and_unchecked_as_failures(files, tmp_path, capsys):
    report = tmp_path / "strict.xml"
    assert _verify(files, "unknown", "--junit", report, "--strict", capsys=capsys)[0] == 1
    suite, cases = _junit(report)
    assert suite.get("skipped") == "0" and int(suite.get("failures")) >= 2
    assert {
        case.find("failure").get("type") for case in cases if case.find("failure") is not None
    } == {
        "SKIP",
        "UNCHECKED",
    }


@pytest.mark.parametrize("target", ["trace", "scenario", "a link to the trace", "a folder"])
def test_a_junit_report_on_an_input_or_a_folder_is_refused_before_anything(
    files, target, tmp_path, capsys
):
    before = {name: files[name].read_bytes() for name in ("trace", "clean")}
    if target == "trace":
        path = files["trace"]
    elif target == "scenario":
        path = files["clean"]
    elif target == "a folder":
        path = tmp_path
    else:
        path = tmp_path / "linked.log"
        os.link(files["trace"], path)
    status, out, err = _verify(files, "clean", "--junit", path, capsys=capsys)
    assert (status, out) == (2, "") and len(err.splitlines()) == 1 and "--junit" in err
    assert {name: files[name].read_bytes() for name in ("trace", "clean")} == before


def test_a_junit_report_into_a_fifo_reaches_its_reader_whole_and_leaves_it_a_fifo(
    files, tmp_path, capsys
):
    """As every output (``bus/outputs.py``): a FIFO is written through, never replaced."""
    reader = FifoReader(tmp_path / "report.xml")
    status, _, _ = _verify(files, "clean", "--junit", reader.path, capsys=capsys)
    suite = ET.fromstring(reader.received()).find("testsuite")
    assert status == 0 and suite is not None and int(suite.get("tests")) > 10
    assert stat.S_ISFIFO(os.lstat(reader.path).st_mode)


def test_the_junit_report_is_checked_before_the_trace_is_read(tmp_path, capsys):
    """A missing trace would be reported once read: the bad --junit comes first."""
    argv = ["trace", "verify", tmp_path / "none.log", "--scenario", tmp_path / "none.json"]
    status, _, err = run_main([*argv, "--junit", tmp_path / "no" / "such" / "r.xml"], capsys)
    assert status == 2 and err.startswith("wsan trace: error: --junit") and "none" not in err


def test_a_verify_refused_leaves_an_earlier_junit_report_as_it_was(files, tmp_path, capsys):
    report = tmp_path / "kept.xml"
    report.write_text("<earlier/>")
    missing = tmp_path / "missing.json"
    argv = ["trace", "verify", files["trace"], "--scenario", missing, "--junit", report]
    assert run_main(argv, capsys)[0] == 2
    assert report.read_text() == "<earlier/>" and not list(tmp_path.glob("*.partial*"))


def test_the_help_documents_every_exit_status_and_strict(capsys):
    status, out, _ = run_main(["trace", "verify", "--help"], capsys)
    assert status == 0 and "--strict" in out and "--junit" in out and "--json" in out
    for code, meaning in EXIT_MEANINGS.items():
        assert f"  {code}  {meaning}" in out
