"""Frozen database: what the bus does while PostgreSQL stops answering.

The set-up of ``tests/engine/test_faults_db.py`` (imported from there, not copied):
``bbv simulate`` on TCP, ``bbv run`` on PostgreSQL through a TCP proxy, camera
``gate`` on a tour with a 2 s wash every 4 s, camera ``quay`` walking two presets at a
1 s dwell. Each run starts on a database of its own, waits for a wash ON to reach
``gate``, freezes the proxy for ``--freeze`` seconds (every connection open, nothing
answered: a hung server) and thaws it. Printed per run, from the simulator's own
stamps:

* the longest interval between ``quay``'s go-tos from a second before the freeze to
  a second after the thaw, against the planned 1 s;
* wash ONs that reached ``gate`` while frozen (must be 0), and ONs after the thaw off
  their planned time (a late ON for a step due while frozen; must be 0);
* the longest ``bbv status --json`` answer while frozen, how long after the freeze
  status first showed the database fault, and the lease states it showed.

Then the same figures from a run whose database is left alone, for comparison.

Run:  BBV_TEST_PG_URL=postgresql+psycopg://USER@HOST:PORT/DB \\
      .venv/bin/python bench/frozen_db.py [--runs 10] [--freeze 6.5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from pathlib import Path

# The set-up lives with the test it serves; the repository root makes it importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scheduler.bus.stats import percentile
from tests.engine.test_faults_db import (
    DWELL_S,
    FREEZE_S,
    TOLERANCE_S,
    WASH_PERIOD_S,
    FrozenDbRig,
    freeze_after_a_wash,
    gaps,
    gotos,
    ons_between,
    own_database,
)
from tests.engine.test_processes import _logged_at


@dataclass
class RunResult:
    frozen: bool
    longest_gap_s: float  # quay's longest go-to interval around the freeze
    gaps_n: int
    ons_while_frozen: int
    ons_off_plan: int  # ONs after the freeze began, away from their planned time
    ons_refused: int  # "not sent" lines in the engine's log
    status_max_s: float
    fault_after_s: float | None  # freeze to the first status showing the database fault
    #: the first refused ON's log line, and the thaw, after that ON's planned time
    refused_said_after_due_s: float | None
    thaw_after_due_s: float
    leases: list[str]


def one_run(base: str, freeze_s: float, *, freeze: bool) -> RunResult:
    with own_database(base) as url, tempfile.TemporaryDirectory() as tmp:
        rig = FrozenDbRig(Path(tmp) / "site", url)
        try:
            seen = freeze_after_a_wash(rig, freeze_s, freeze=freeze)
            resumed = rig.sim.wait_command(1, "aux wash on", 3 * WASH_PERIOD_S, after=seen.thawed)
            # Until quay's go-to a dwell after the thaw is in: the last gap counted.
            rig.sim.child.wait_for(
                lambda: next((t for t in gotos(rig.sim, 2) if t > seen.thawed + DWELL_S), None),
                3 * DWELL_S,
                "quay's go-to after the thaw",
            )
        finally:
            rig.stop()
        walk = gaps(gotos(rig.sim, 2), seen.frozen - DWELL_S, seen.thawed + DWELL_S)
        off_plan = 0
        for at in ons_between(rig.sim, seen.frozen, resumed + 0.001):
            late = (at - seen.on_before) % WASH_PERIOD_S
            off_plan += min(late, WASH_PERIOD_S - late) >= TOLERANCE_S
        faults = [
            s.asked - seen.frozen
            for s in seen.statuses
            if any(f.startswith("database: not answering") for f in s.faults)
        ]
        # Wall times: the simulator stamps each frame with both clocks.
        on_wall = next(
            datetime.fromisoformat(e["time"])
            for at, e in rig.sim.events()
            if at == seen.on_before and e["command"] == "aux wash on"
        )
        due = on_wall + timedelta(seconds=WASH_PERIOD_S)
        refused = [
            _logged_at(text)
            for text in rig.engine.text().splitlines()
            if "ON of camera gate not sent:" in text
        ]
        return RunResult(
            frozen=freeze,
            longest_gap_s=max(walk),
            gaps_n=len(walk),
            ons_while_frozen=len(ons_between(rig.sim, seen.frozen, seen.thawed)),
            ons_off_plan=off_plan,
            ons_refused=rig.engine.text().count("ON of camera gate not sent:"),
            status_max_s=max(s.took_s for s in seen.statuses),
            fault_after_s=min(faults, default=None),
            refused_said_after_due_s=((refused[0] - due).total_seconds() if refused else None),
            thaw_after_due_s=seen.thawed - seen.on_before - WASH_PERIOD_S,
            leases=sorted({lease for s in seen.statuses for lease in s.leases}),
        )


def line(n: str, r: RunResult) -> str:
    fault = "-" if r.fault_after_s is None else f"{r.fault_after_s:.1f} s"
    said = r.refused_said_after_due_s
    refusal = "-" if said is None else f"{said:+.2f} s ({r.thaw_after_due_s:+.2f})"
    return (
        f"{n:>8}  {r.longest_gap_s * 1000:8.1f} ms ({(r.longest_gap_s - DWELL_S) * 1000:+6.1f})"
        f"  {r.gaps_n:4d}  {r.ons_while_frozen:6d}  {r.ons_off_plan:6d}  {r.ons_refused:7d}"
        f" {refusal:>17}"
        f"  {r.status_max_s * 1000:7.0f} ms  {fault:>8}  {','.join(r.leases)}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--freeze", type=float, default=FREEZE_S, help="seconds frozen")
    parser.add_argument("--pg-url", default=os.environ.get("BBV_TEST_PG_URL"))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not args.pg_url:
        parser.error("give --pg-url or set BBV_TEST_PG_URL (a PostgreSQL server to use)")
    runs = [one_run(args.pg_url, args.freeze, freeze=True) for _ in range(args.runs)]
    calm = one_run(args.pg_url, args.freeze, freeze=False)
    longest = [r.longest_gap_s for r in runs]
    summary = {
        "runs": args.runs,
        "freeze_s": args.freeze,
        "planned_gap_s": DWELL_S,
        "longest_gap_max_s": max(longest),
        "longest_gap_p50_s": percentile(longest, 50),
        "ons_while_frozen_total": sum(r.ons_while_frozen for r in runs),
        "ons_off_plan_total": sum(r.ons_off_plan for r in runs),
        "status_max_s": max(r.status_max_s for r in runs),
        "unfrozen_longest_gap_s": calm.longest_gap_s,
    }
    if args.json:
        print(json.dumps({"runs": [asdict(r) for r in runs], "unfrozen": asdict(calm), **summary}))
        return 0
    print(f"frozen database, {args.freeze:g} s per run; quay planned at {DWELL_S:g} s")
    print(
        "     run  longest quay gap (vs plan)  gaps  ONs-frz  late-ON  refused said (thaw) v due"
        "  status max  fault at  lease"
    )
    for i, r in enumerate(runs, 1):
        print(line(str(i), r))
    print(line("unfrozen", calm))
    print(
        f"longest gap: max {max(longest) * 1000:.1f} ms,"
        f" p50 {percentile(longest, 50) * 1000:.1f} ms"
        f" (unfrozen {calm.longest_gap_s * 1000:.1f} ms); wash ONs while frozen:"
        f" {summary['ons_while_frozen_total']}; late ONs: {summary['ons_off_plan_total']};"
        f" status answered within {summary['status_max_s'] * 1000:.0f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
