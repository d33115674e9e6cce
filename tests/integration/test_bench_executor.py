"""scripts/bench_executor.py, briefly: both executors serve the timer (the figure is per callback, so a variant
that served none would print a meaningless one) and the comparison line is printed."""

import importlib.util
import re
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_executor.py"


def test_both_executors_serve_the_timer(capfd, ros_domain):
    spec = importlib.util.spec_from_file_location("bench_executor", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--seconds", "0.3", "--rounds", "1", "--domain", str(ros_domain)]) == 0
    out = capfd.readouterr().out
    counts = {
        m.group(1): int(m.group(2))
        for m in re.finditer(
            r"(single_threaded|events)\s+\d+ us CPU per "
            r"callback \((\d+) callbacks",
            out,
        )
    }
    assert set(counts) == {"single_threaded", "events"} and min(counts.values()) > 50, out
    assert re.search(r"ratio events / single_threaded \d+\.\d\d", out), out
