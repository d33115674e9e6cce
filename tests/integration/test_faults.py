"""Fault injection mid-spray on the shipped graph (spray_eval.faults; lockstep, so the figures do not depend on the
machine's load): each fault in turn, and the stop-time targets of issue 14 asserted on what the arm did (the
simulator's own events): decelerating within 50 ms of the last valid command, at rest within its braking time
+ 50 ms (or the hung process back while it was still braking), the nozzle closed within 50 ms; an input the
driver must reject is rejected, never moves the arm, and the run goes on. A safety property: never skipped.

Run: scripts/run.sh python -m pytest tests/integration/test_faults.py -q   (~20 s per fault)
The table of docs/RESULTS.md §6: scripts/run.sh python -m spray_eval.faults
"""

import pytest

from spray_eval.faults import FAULTS, format_table, run_fault


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name.split(" (")[0].replace(" ", "_") for f in FAULTS])
def test_the_arm_stops_in_time_whatever_fails(fault, ros_domain, tmp_path):
    result = run_fault(fault, ros_domain, tmp_path)
    table = format_table([result])
    print(table)
    print("\n".join(result.notes))  # a process that outlived its launcher, stopped by run_fault (not a verdict)
    assert not result.problems(), table
    if fault.stops_arm:
        assert result.last_valid is not None and result.decelerating is not None, table
    else:
        assert result.rejected and result.went_on, table
