"""``handover bench reliability``: run the reliability suites and write one JSON report.

What ``make reliability`` runs. The suites are plain pytest folders (``SUITES``); this
runner starts pytest on them with ``HANDOVER_RELIABILITY=full`` (so every suite uses its
full counts instead of the CI subset) and ``HANDOVER_RELIABILITY_RECORD`` naming a
JSON-lines file. Each test appends what it did to that file through ``record()``:

    {"kind": "bad_input", "name": "rpc/move", "count": 800, "outcome": "rejected",
     "distance_breaches": 0, "lost_state": 0, "details": {...}}

``kind`` is one of ``KINDS`` (a later suite may add its own; unknown kinds are counted
under their own name). ``count`` is how many cases the record stands for (payloads
tried, faults injected, scenarios run). ``distance_breaches`` counts moments the robot
came closer to a person than the safety margin (a scenario also says, in
``robot_motion_breaches``, whether the robot's own motion was closing the gap then;
records without it count every breach as the robot's); ``lost_state`` counts accepted state
that went missing or came back wrong (a goal, a counter, a restart that forgot). The
bar is zero of both, every test passed.

Per-test outcomes come from pytest's own JUnit XML, so a suite need not record anything
for its tests to appear in the report; ``record()`` adds the domain counts. Outside the
runner (``make test``) ``record()`` does nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path
from typing import Any, TextIO

__all__ = ["run", "record", "full_run", "summarize", "junit_outcomes", "KINDS", "SUITES", "RECORD_ENV", "LEVEL_ENV"]

RECORD_ENV = "HANDOVER_RELIABILITY_RECORD"
LEVEL_ENV = "HANDOVER_RELIABILITY"
KINDS = ("scenario", "fault", "bad_input", "host_link", "security", "soak")
_TOTAL_NAMES = {"scenario": "scenarios_run", "fault": "faults_injected",
                "bad_input": "bad_inputs_tried", "host_link": "link_cuts",
                "security": "security_checks", "soak": "soak_cycles"}
# Test folders (relative to the repository) that make up the reliability suite; later
# parts of issue 9 (scenarios, fault injection) add theirs here.
SUITES = ("tests/reliability",)
_REPO = Path(__file__).resolve().parents[1]


def full_run() -> bool:
    """True when the full counts are wanted (``HANDOVER_RELIABILITY=full``)."""
    return os.environ.get(LEVEL_ENV, "").lower() == "full"


def record(kind: str, name: str, *, outcome: str, count: int = 1,
           distance_breaches: int = 0, lost_state: int = 0, **details: Any) -> None:
    """Append one record to the file named by ``HANDOVER_RELIABILITY_RECORD`` (if set).

    One line per call, written with a single ``write`` in append mode, so records from
    several processes of one run do not interleave within a line.
    """
    path = os.environ.get(RECORD_ENV)
    if not path:
        return
    line = json.dumps({"kind": kind, "name": name, "count": int(count), "outcome": outcome,
                       "distance_breaches": int(distance_breaches),
                       "lost_state": int(lost_state), "details": details},
                      default=str) + "\n"
    with open(path, "a", encoding="utf-8") as f:
        f.write(line)


def summarize(records: list[dict], tests: list[dict], exit_code: int, level: str) -> dict:
    """The report: totals per kind, outcomes, breaches, lost state, and the bar."""
    by_kind: dict[str, dict] = {}
    for r in records:
        entry = by_kind.setdefault(r["kind"], {"count": 0, "records": 0, "outcomes": Counter()})
        entry["count"] += r["count"]
        entry["records"] += 1
        entry["outcomes"][r["outcome"]] += r["count"]
    totals = {_TOTAL_NAMES.get(kind, kind): by_kind.get(kind, {"count": 0})["count"]
              for kind in sorted(set(KINDS) | set(by_kind))}
    outcomes = Counter(t["outcome"] for t in tests)
    breaches = sum(r["distance_breaches"] for r in records)
    by_robot = sum(r["details"].get("robot_motion_breaches", r["distance_breaches"])
                   for r in records)
    lost = sum(r["lost_state"] for r in records)
    return {
        "level": level,
        "tests": {"total": len(tests), **{k: outcomes.get(k, 0)
                                          for k in ("passed", "failed", "error", "skipped")}},
        "totals": totals,
        "distance_breaches": breaches,
        "distance_breaches_robot_closing": by_robot,
        "lost_or_corrupted_state": lost,
        "bar_met": (exit_code == 0 and breaches == 0 and lost == 0
                    and outcomes.get("failed", 0) == 0 and outcomes.get("error", 0) == 0),
        "by_kind": {k: {**v, "outcomes": dict(v["outcomes"])} for k, v in sorted(by_kind.items())},
        "test_outcomes": tests,
        "records": records,
    }


def junit_outcomes(path: Path) -> list[dict]:
    """Per-test outcome from pytest's JUnit XML (passed, failed, error, skipped)."""
    if not path.exists():
        return []
    out = []
    for case in ET.parse(path).getroot().iter("testcase"):
        outcome, message = "passed", ""
        for child in case:
            if child.tag in ("failure", "error", "skipped"):
                outcome = "failed" if child.tag == "failure" else child.tag
                message = (child.get("message") or "")[:500]
                break
        out.append({"test": f"{case.get('classname')}::{case.get('name')}",
                    "outcome": outcome, "seconds": float(case.get("time") or 0.0),
                    **({"message": message} if message else {})})
    return out


def _read_records(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bench reliability",
                                description="run the reliability suites, write a JSON report")
    p.add_argument("--suite", action="append", default=None,
                   help=f"test folder or file, relative to the repository (repeatable; "
                        f"default: {', '.join(SUITES)})")
    p.add_argument("--quick", action="store_true",
                   help="the CI counts instead of the full ones")
    p.add_argument("--output", help="also write the report to this file")
    p.add_argument("-k", dest="keyword", help="only tests matching this pytest expression")
    return p


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    args = _parser().parse_args(argv)
    suites = [str(_REPO / s) for s in (args.suite or SUITES)]
    missing = [s for s in suites if not Path(s).exists()]
    if missing:
        raise SystemExit(f"handover bench reliability: no such suite {missing} (the suites "
                         f"live in a source checkout of safe-handover)")
    with tempfile.TemporaryDirectory(prefix="handover-reliability-") as tmp:
        records_path, junit = Path(tmp) / "records.jsonl", Path(tmp) / "junit.xml"
        env = {**os.environ, RECORD_ENV: str(records_path),
               LEVEL_ENV: "ci" if args.quick else "full"}
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               f"--junitxml={junit}", *suites, *(["-k", args.keyword] if args.keyword else [])]
        started = time.monotonic()
        proc = subprocess.run(cmd, cwd=_REPO, env=env, text=True,
                              stdout=None if progress else subprocess.PIPE,
                              stderr=subprocess.STDOUT if not progress else None)
        seconds = time.monotonic() - started
        report = summarize(_read_records(records_path), junit_outcomes(junit),
                           proc.returncode, env[LEVEL_ENV])
    report = {"suites": [str(Path(s).relative_to(_REPO)) for s in suites],
              "pytest_exit_code": proc.returncode, "seconds": round(seconds, 1), **report}
    if proc.returncode != 0 and proc.stdout:
        report["pytest_tail"] = proc.stdout.splitlines()[-40:]
    if args.output:
        Path(args.output).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


if __name__ == "__main__":
    result = run(sys.argv[1:], progress=sys.stderr)
    print(json.dumps({k: v for k, v in result.items() if k not in ("records", "test_outcomes")},
                     indent=2))
    sys.exit(0 if result["bar_met"] else 1)
