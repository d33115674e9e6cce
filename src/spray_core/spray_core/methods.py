"""The servo methods, named once: what the planner's `method` parameter, the graph file's `settings.method` and the
benchmarks accept."""

from __future__ import annotations

POTENTIAL_FIELD = "potential_field"  # the paper's improved potential field with IBVS
BASELINE = "baseline"  # the image-moment servo of the paper's reference [6]
METHODS = (POTENTIAL_FIELD, BASELINE)
METHOD_LABELS = {BASELINE: "image moments [6]", POTENTIAL_FIELD: "improved potential field"}  # in tables
