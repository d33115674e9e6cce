"""The servo methods, named once: what the planner's `method` parameter, the graph file's `settings.method` and the
benchmarks accept. The paper compares two (the improved potential field and ref. [6]); the others are the ablation
(docs/RESULTS.md, "What each term buys"): the same servo with terms taken out, and a peer a practitioner would pick.
"""

from __future__ import annotations

POTENTIAL_FIELD = "potential_field"  # the paper's improved potential field with IBVS: every term
BASELINE = "baseline"  # the image-moment servo of the paper's reference [6], as written
BASELINE_FEEDFORWARD = "baseline_ff"  # ref. [6] with the crop-velocity feed-forward (no plan, no constraints)
PF_ATTRACTION = "pf_attraction"  # the potential field's attraction and velocity terms only
PF_FOV = "pf_fov"  # ... plus the field-of-view constraint (no joint-limit term)
ADAPTIVE_IBVS = "adaptive_ibvs"  # IBVS with ViSP's adaptive gain and the same feed-forward
MPC_SERVO = "mpc"  # a constrained visual servo: a QP over the next frames with the latency and the arm's limits
METHODS = (POTENTIAL_FIELD, BASELINE, BASELINE_FEEDFORWARD, PF_ATTRACTION, PF_FOV, ADAPTIVE_IBVS, MPC_SERVO)
PAPER_METHODS = (BASELINE, POTENTIAL_FIELD)  # the paper's Table 1, in its order
ABLATION = (BASELINE, BASELINE_FEEDFORWARD, PF_ATTRACTION, PF_FOV, POTENTIAL_FIELD, ADAPTIVE_IBVS)  # (a)..(f)
METHOD_LABELS = {  # in tables
    BASELINE: "image moments [6]",
    POTENTIAL_FIELD: "improved potential field",
    BASELINE_FEEDFORWARD: "[6] + feed-forward",
    PF_ATTRACTION: "PF: attraction + velocity",
    PF_FOV: "PF: + field of view",
    ADAPTIVE_IBVS: "IBVS adaptive gain + feed-forward",
    MPC_SERVO: "constrained MPC servo",
}
