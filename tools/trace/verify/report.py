"""``trace verify``'s verdicts for programs: one JSON object, or a JUnit XML report
(one testcase per check) that CI systems show as a test run."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections import Counter

from wsan_nav.tools.provenance import version
from wsan_nav.tools.trace.exits import EXIT_MEANINGS
from wsan_nav.tools.trace.verify.checks import (
    FAIL,
    PASS,
    SKIP,
    UNCHECKED,
    WARN,
    Check,
    exit_status,
)

#: the statuses in the order the summary line counts them, and its word for each
COUNTED = {
    PASS: "passed",
    SKIP: "skipped",
    UNCHECKED: "unchecked",
    WARN: "warnings",
    FAIL: "failed",
}
SUITE = "wsan trace verify"
#: characters XML 1.0 cannot hold at all (a scenario's hostile key may bring one)
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def counts(checks: list[Check]) -> dict[str, int]:
    """How many checks have each status (every status, zeros too)."""
    found = Counter(check.status for check in checks)
    return {status: found[status] for status in COUNTED}


def summary_line(checks: list[Check]) -> str:
    """``30 passed, 1 skipped, 0 unchecked, 0 warnings, 0 failed``."""
    return ", ".join(f"{n} {COUNTED[status]}" for status, n in counts(checks).items())


def as_json(checks: list[Check], strict: bool, trace: str, scenario: str) -> dict:
    """Every check with its status and reason, the counts, and the exit status with
    what it means."""
    status = exit_status(checks, strict)
    return {
        "version": version(),
        "trace": trace,
        "scenario": scenario,
        "strict": strict,
        "checks": [{"name": c.name, "status": c.status, "detail": c.detail} for c in checks],
        "counts": counts(checks),
        "exit_status": status,
        "meaning": EXIT_MEANINGS[status],
    }


def junit(checks: list[Check], strict: bool, trace: str) -> bytes:
    """A JUnit XML report: a FAIL is a failure (with ``strict``, a SKIP or an UNCHECKED
    too), a SKIP or an UNCHECKED is skipped with its reason, a WARN passes with its
    reason as the case's output."""
    suite = ET.Element("testsuite", name=SUITE, tests=str(len(checks)), errors="0")
    failed = skipped = 0
    for check in map(_xml_safe, checks):
        case = ET.SubElement(suite, "testcase", classname=SUITE, name=check.name)
        message = f"{check.status}: {check.detail}"
        if check.status == FAIL or (strict and check.status in (SKIP, UNCHECKED)):
            failed += 1
            ET.SubElement(case, "failure", message=message, type=check.status).text = check.detail
        elif check.status in (SKIP, UNCHECKED):
            skipped += 1
            ET.SubElement(case, "skipped", message=message)
        elif check.status == WARN:
            ET.SubElement(case, "system-out").text = message
    suite.set("failures", str(failed))
    suite.set("skipped", str(skipped))
    properties = ET.Element("properties")
    for name, value in (("trace", trace), ("version", version())):
        ET.SubElement(properties, "property", name=name, value=value)
    suite.insert(0, properties)
    root = ET.Element("testsuites", name=SUITE, tests=str(len(checks)))
    root.set("failures", str(failed))
    root.set("skipped", str(skipped))
    root.append(suite)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _xml_safe(check: Check) -> Check:
    """The check with what XML cannot hold written as escapes (``\\x01``)."""

    def safe(text: str) -> str:
        return _NOT_XML.sub(lambda m: m.group().encode("unicode_escape").decode(), text)

    return Check(safe(check.name), check.status, safe(check.detail))
