"""The ablation: what each term of the improved method buys, against strong baselines (docs/RESULTS.md §8).

Six methods (spray_core.methods.ABLATION) run the benchmark's closed loop on the same rows, seeds and jolts:
(a) ref. [6] as written, (b) ref. [6] with the crop-velocity feed-forward, (c) the potential field's attraction and
velocity terms only, (d) plus the field-of-view constraint, (e) plus the joint-limit constraint (the full method),
(f) IBVS with ViSP's adaptive gain and the same feed-forward.

1. Gain sweep: each method at each of `--gains` on rows of their own (seeds from `--seed` + 1), so the gain is not
   chosen on the rows it is judged on; each method keeps its best gain (most effective sprays; a tie: the lower).
2. Comparison: each method at its best gain on the evaluation rows (seeds from `--seed`), per speed band: the
   effective rate with its 95 % Wilson interval and the paired difference against (b) on the same leaves, with the
   constraint counts (field-of-view losses while targeting, joint-limit band entries, closest joint margin,
   hard-stop hits).
3. Conditions where the constraints should matter, each alone, at the middle band: harsher jolts, more actuation
   latency, elongated leaves, leaves far off the row line (acquired at the image border, large initial offsets).

Everything else is the shipped graph's configuration (`configuration.resolve`, the launcher's `--set` on top).
Output (`--out`, default out/ablation): `ablation.md`, `leaves.csv`, `summary.json`. `--help` for the options.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spray_core.methods import ABLATION, BASELINE_FEEDFORWARD, METHOD_LABELS, METHODS
from spray_launch.cli import add_override_argument

from . import benchmark as bm
from .stats import paired_difference, wilson_interval

DEFAULT_BANDS = ((0.10, 0.15), (0.25, 0.30))
DEFAULT_GAINS = (4.0, 8.0, 12.0, 16.0)
REFERENCE = BASELINE_FEEDFORWARD  # the paired differences are against (b)
CONDITIONS = bm.CONDITIONS  # name -> (scenario overrides, graph overrides): one factor each
# the conditions where the constraints should matter (RESULTS.md §8)
DEFAULT_CONDITIONS = ("harsh jolts", "latency +50 ms", "elongated leaves", "far off the row")


@dataclass(frozen=True)
class Variant:
    """A method at a gain, in a condition."""

    method: str
    gain: float
    condition: str = "default"
    scenario: dict = field(default_factory=dict)
    graph: tuple = ()

    @property
    def label(self) -> str:
        return f"{self.method}@{self.gain:g}/{self.condition}"


@dataclass
class AblationSpec(bm.RunSpec):
    """A benchmark run of a variant (its scenario overrides in `extra_scenario`)."""

    variant: str = ""


def parse_floats(text: str) -> list[float]:
    values = [float(x) for x in str(text).split(",") if x.strip()]
    if not values or any(not np.isfinite(v) or v <= 0 for v in values):
        raise ValueError(f"need positive numbers separated by commas, got {text!r}")
    return values


def parse_names(text: str, known, what: str) -> list[str]:
    names = [x.strip() for x in str(text).split(",") if x.strip()]
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise ValueError(f"{what} must be among {', '.join(known)}, got {text!r}")
    return names


def specs_for(variant: Variant, bands, runs: int, leaves: int, base_seed: int) -> list[AblationSpec]:
    return [
        AblationSpec(
            **{**vars(s), "trace": False, "condition": variant.condition, "extra_scenario": variant.scenario},
            variant=variant.label,
        )
        for s in bm.make_specs([variant.method], bands, runs, leaves, base_seed, trace=False)
    ]


def run_variants(variants, bands, runs, leaves, base_seed, jobs, base_overrides, graph, progress) -> dict:
    """{variant label: [run results]} of every variant's runs (configurations resolved here: a bad override fails
    before any run)."""
    from . import configuration

    work = []
    for v in variants:
        configs = configuration.resolve(
            [*base_overrides, *v.graph, f"method={v.method}", f"planner.servo_gain={v.gain}"], graph
        )
        work += [(s, configs) for s in specs_for(v, bands, runs, leaves, base_seed)]
    work.sort(key=lambda job: job[0].speed)  # the long (slow) runs first
    out: dict = {v.label: [] for v in variants}
    t0 = time.perf_counter()

    def on_result(r):
        out[r["spec"]["variant"]].append(r)
        done = sum(len(x) for x in out.values())
        eff = sum(x["effective"] for x in r["rows"])
        progress(
            f"[{done:>3}/{len(work)}] {r['spec']['variant']:<32} {bm.band_label(r['spec']['band'])} "
            f"run {r['spec']['run']}: {eff}/{len(r['rows'])} effective | {time.perf_counter() - t0:.0f} s"
        )

    bm.run_all(work, jobs, on_result)
    return out


def effective_by_leaf(results) -> dict:
    """{(band, seed, leaf id): effective?} of one variant's runs."""
    return {(r["band"], r["seed"], r["leaf_id"]): bool(r["effective"]) for res in results for r in res["rows"]}


def cell(results, band: str, reference=None) -> dict:
    rows = [r for res in results for r in res["rows"] if r["band"] == band]
    runs = [res for res in results if bm.band_label(res["spec"]["band"]) == band]
    k, n = sum(r["effective"] for r in rows), len(rows)
    lo, hi = wilson_interval(k, n)
    c = {
        "effective": k,
        "leaves": n,
        "rate": k / n if n else float("nan"),
        "ci": (lo, hi),
        "converge_mean": bm._stat([r["converge_time"] for r in rows], np.mean),
        "fov_losses": sum(res["constraints"]["fov_losses"] for res in runs),
        "joint_approaches": sum(res["constraints"]["joint_approaches"] for res in runs),
        "min_joint_margin": min((res["constraints"]["min_joint_margin"] for res in runs), default=float("nan")),
        "hard_stop_hits": sum(res["constraints"]["hard_stop_hits"] for res in runs),
    }
    if reference is not None:
        mine = {key: v for key, v in effective_by_leaf(results).items() if key[0] == band}
        ref = {key: v for key, v in effective_by_leaf(reference).items() if key[0] == band}
        d = paired_difference(mine, ref)
        c["paired"] = {
            "difference": d.difference,
            "ci": d.interval(),
            "n": d.n,
            "only_this": d.a_only,
            "only_reference": d.b_only,
        }
    return c


def best_gain(effective_by_gain: dict) -> float:
    """The gain with the most effective sprays ({gain: (effective, leaves)}); a tie goes to the lower gain."""
    return max(effective_by_gain, key=lambda g: (effective_by_gain[g][0], -g))


def pct(x: float) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{100 * x:.0f} %"


def ci_text(ci) -> str:
    return f"{100 * ci[0]:.0f}–{100 * ci[1]:.0f} %"


def signed_ci(ci) -> str:
    return f"{100 * ci[0]:+.0f} … {100 * ci[1]:+.0f}"


def versus_reference(method: str, c: dict) -> str:
    p = c.get("paired")
    return "–" if method == REFERENCE or p is None else f"{100 * p['difference']:+.0f} ({signed_ci(p['ci'])})"


def rate_cells(method: str, c: dict) -> str:
    """The columns both tables share: effective, rate (CI), against (b) (CI)."""
    return f"{c['effective']}/{c['leaves']} | {pct(c['rate'])} ({ci_text(c['ci'])}) | {versus_reference(method, c)}"


def constraint_cells(c: dict) -> str:
    return (
        f"{c['fov_losses']} | {c['joint_approaches']} | {bm._f(c['min_joint_margin'], '.3f')} | {c['hard_stop_hits']}"
    )


def markdown(sweep, best, comparison, conditions, meta) -> str:
    lines = [
        "# Ablation: what each term of the improved method buys",
        "",
        f"Command: `{meta['command']}` ({meta['wall_time']:.0f} s wall, {meta['jobs']} jobs). "
        f"{meta['leaves']} leaves per run; default scenario with its jolts; everything else the shipped graph's.",
        "",
        f"## 1. Gain sweep ({meta['sweep_runs']} runs per band, rows of their own: seeds from {meta['seed'] + 1})",
        "",
        "| Method | " + " | ".join(f"λ = {g:g}" for g in meta["gains"]) + " | best |",
        "|---|" + "---|" * (len(meta["gains"]) + 1),
    ]
    for m in meta["methods"]:
        cells = []
        for g in meta["gains"]:
            k, n = sweep[m][g]
            cells.append(f"{k}/{n}")
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(cells) + f" | {best[m]:g} |")
    lines += [
        "",
        f"## 2. Comparison at each method's best gain ({meta['runs']} runs per band, seeds from {meta['seed']})",
        "",
        "Rate with its 95 % Wilson interval; paired difference against (b) on the same leaves, with its 95 % "
        "interval (percentage points); FOV losses: the tracked leaf lost or on the border while targeted "
        "(entries); JL: joint-limit band entries (θ = the planner's joint_band), closest joint margin, "
        "hard-stop hits.",
        "",
        "| Speed (mm/s) | Method | λ | Effective | Rate (95 % CI) | vs (b) (95 % CI) | Converge (s) | "
        "FOV losses | JL entries | Closest margin (rad) | Hard stops |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for band in meta["bands"]:
        for m in meta["methods"]:
            c = comparison[m][band]
            lines.append(
                f"| {bm.band_mm(tuple(map(float, band.split('-'))))} | {METHOD_LABELS[m]} | {best[m]:g} | "
                f"{rate_cells(m, c)} | {bm._f(c['converge_mean'], '.2f')} | {constraint_cells(c)} |"
            )
    if conditions:
        lines += [
            "",
            f"## 3. Conditions where the constraints should matter ({meta['condition_band']} m/s, "
            f"{meta['condition_runs']} runs each, seeds from {meta['seed']}, each factor alone)",
            "",
            "| Condition | Method | Effective | Rate (95 % CI) | vs (b) (95 % CI) | FOV losses | JL entries | "
            "Closest margin (rad) | Hard stops |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, per_method in conditions.items():
            for m in meta["methods"]:
                c = per_method[m]
                lines.append(f"| {name} | {METHOD_LABELS[m]} | {rate_cells(m, c)} | {constraint_cells(c)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="spray_ablation", description=__doc__.split("\n")[0])
    ap.add_argument("--methods", default=",".join(ABLATION), help=f"comma-separated, of {','.join(METHODS)}")
    ap.add_argument(
        "--bands",
        default=",".join(bm.band_label(b) for b in DEFAULT_BANDS),
        help="speed bands in m/s (default: the paper's two)",
    )
    ap.add_argument("--gains", default=",".join(f"{g:g}" for g in DEFAULT_GAINS), help="the sweep's servo gains λ")
    ap.add_argument("--sweep-runs", type=int, default=2, help="runs per band and gain in the sweep")
    ap.add_argument("--runs", type=int, default=5, help="runs per band in the comparison")
    ap.add_argument(
        "--conditions",
        default=",".join(DEFAULT_CONDITIONS),
        help=f"comma-separated of {', '.join(CONDITIONS)} ('' for none)",
    )
    ap.add_argument("--condition-band", default="0.25-0.30")
    ap.add_argument("--condition-runs", type=int, default=3)
    ap.add_argument("--leaves", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    add_override_argument(ap, "override the graph as the launcher does (the method and gain come from the ablation)")
    ap.add_argument("--graph", default="")
    ap.add_argument("--out", default="out/ablation")
    a = ap.parse_args(argv)
    try:
        methods = parse_names(a.methods, METHODS, "--methods")
        bands = bm.parse_bands(a.bands)
        cond_band = bm.parse_bands(a.condition_band)
        gains = parse_floats(a.gains)
        conditions = parse_names(a.conditions, list(CONDITIONS), "--conditions") if a.conditions.strip() else []
    except ValueError as exc:
        ap.error(str(exc))
    if min(a.sweep_runs, a.runs, a.condition_runs, a.leaves, a.jobs) < 1:
        ap.error("run counts, --leaves and --jobs must be >= 1")
    if REFERENCE not in methods:
        ap.error(f"the paired differences need {REFERENCE} among --methods")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    graph = a.graph or None
    t0 = time.perf_counter()

    def progress(text):
        print(text, flush=True)

    common = dict(leaves=a.leaves, jobs=a.jobs, base_overrides=a.overrides, graph=graph, progress=progress)
    print(
        f"ablation 1/3: gain sweep, {len(methods)} methods × {len(gains)} gains × {len(bands)} bands × "
        f"{a.sweep_runs} runs",
        flush=True,
    )
    try:
        sweep_res = run_variants(
            [Variant(m, g) for m in methods for g in gains], bands, a.sweep_runs, base_seed=a.seed + 1, **common
        )
    except ValueError as exc:  # LaunchError, ConfigError: before any run
        ap.error(f"invalid configuration: {exc}")
    sweep, best = {}, {}
    for m in methods:
        sweep[m] = {}
        for g in gains:
            rows = [r for res in sweep_res[Variant(m, g).label] for r in res["rows"]]
            sweep[m][g] = (sum(r["effective"] for r in rows), len(rows))
        best[m] = best_gain(sweep[m])
    print("best gains: " + ", ".join(f"{m} {best[m]:g}" for m in methods), flush=True)

    print(f"ablation 2/3: comparison, {len(methods)} methods × {len(bands)} bands × {a.runs} runs", flush=True)
    comp_res = run_variants([Variant(m, best[m]) for m in methods], bands, a.runs, base_seed=a.seed, **common)
    by_method = {m: comp_res[Variant(m, best[m]).label] for m in methods}
    band_labels = [bm.band_label(b) for b in bands]
    comparison = {
        m: {b: cell(by_method[m], b, by_method[REFERENCE] if m != REFERENCE else None) for b in band_labels}
        for m in methods
    }

    cond_cells, cond_res = {}, {}
    if conditions:
        print(
            f"ablation 3/3: conditions, {len(conditions)} × {len(methods)} methods × {a.condition_runs} runs",
            flush=True,
        )
        variants = [Variant(m, best[m], name, *CONDITIONS[name]) for name in conditions for m in methods]
        cond_res = run_variants(variants, cond_band, a.condition_runs, base_seed=a.seed, **common)
        cb = bm.band_label(cond_band[0])
        for name in conditions:
            per = {m: cond_res[Variant(m, best[m], name, *CONDITIONS[name]).label] for m in methods}
            cond_cells[name] = {m: cell(per[m], cb, per[REFERENCE] if m != REFERENCE else None) for m in methods}

    wall = time.perf_counter() - t0
    meta = {
        "command": "python -m spray_eval.ablation " + " ".join(sys.argv[1:] if argv is None else argv),
        "wall_time": wall,
        "jobs": a.jobs,
        "leaves": a.leaves,
        "seed": a.seed,
        "methods": methods,
        "gains": gains,
        "bands": band_labels,
        "runs": a.runs,
        "sweep_runs": a.sweep_runs,
        "condition_band": bm.band_label(cond_band[0]),
        "condition_runs": a.condition_runs,
        "overrides": list(a.overrides),
    }
    md = markdown(sweep, best, comparison, cond_cells, meta)
    (out / "ablation.md").write_text(md)
    rows = []
    for phase, res in (("sweep", sweep_res), ("comparison", comp_res), ("condition", cond_res)):
        for label, results in res.items():
            rows += [{"phase": phase, "variant": label, **r} for x in results for r in x["rows"]]
    bm.write_csv(rows, out / "leaves.csv", ("phase", "variant", *bm.CSV_FIELDS))
    with open(out / "summary.json", "w") as f:
        json.dump(
            {
                "meta": meta,
                "sweep": {m: {str(g): v for g, v in s.items()} for m, s in sweep.items()},
                "best_gain": best,
                "comparison": comparison,
                "conditions": cond_cells,
            },
            f,
            indent=1,
            default=float,
        )
    print()
    print(md)
    print(f"wrote {out / 'ablation.md'}, {out / 'leaves.csv'}, {out / 'summary.json'} in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
