"""Candidate designs judged on the failures as well as the means, over paths in paired trials.

PO-HU, nominal reference, Q = 1000·I, q = 0.4, H = 8, 12 candidates, 500 steps; trial k of
every design meets the same human (seed, k). Paths: the paper's A and B, and the seeded
families (``tuning``: tuned on; ``heldout``: judged on, numerics/path_family.py). Units
(design × path × chunk of trials) run in a process pool and are kept in ``--out``, so a
rerun resumes. Prints, per path and design, C_total's mean ± 95 % CI, median, p95 and max,
the shares of trials whose EE error exceeded 10 and 20 cm, the share of steps at a speed cap
or a position limit, and the paired difference to each of ``--against`` with its
signed-rank p; then the same pooled over each family, with the count of its paths where a
design is better or worse than each reference (signed-rank p < 0.05). A design's name is
one of numerics/candidates.py's DESIGNS, one of SCREENED below, or
``look<depth>x<beam>:<design>`` (that design with a look-ahead); ``--step-time`` also
times one robot's planning step.

Run: ``nice .venv/bin/python scripts/design_study.py --designs paper,nullspace,rings
--paths A,B,tuning --trials 20 --out results/design_study``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.apps.stats import outcome_summary, paired_signed_rank
from cotransport.numerics.candidates import (
    DESIGNS,
    Adapt,
    CandidateDesign,
    DesignName,
    Part,
    Sampling,
)
from cotransport.numerics.closed_loop import run_closed_loop
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.path_family import heldout_family, tuning_family
from cotransport.numerics.planning import PlannerConfig
from cotransport.spec import RunSpec

RING, NULL, RANDOM = Sampling.RING, Sampling.NULLSPACE, Sampling.RANDOM
KEYS = ("cost_total", "cost_total_executed", "ee_error_max", "saturated_fraction", "plan_seconds")


def _rings(*radii: float, sampling: Sampling = RING) -> tuple[Part, ...]:
    return tuple(Part(sampling, r) for r in radii)


#: Designs screened beside the named ones (numerics/candidates.py DESIGNS).
SCREENED: dict[str, CandidateDesign] = {
    "null-0.05": CandidateDesign.single(NULL, 0.05),
    "null-0.1": CandidateDesign.single(NULL, 0.1),
    "ring-0.02": CandidateDesign.single(RING, 0.02),
    "ring-0.05": CandidateDesign.single(RING, 0.05),
    "ring-0.1": CandidateDesign.single(RING, 0.1),
    "null-multi": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1, sampling=NULL)),
    "rings-3": CandidateDesign(_rings(0.02, 0.05, 0.1)),
    "rings-wide": CandidateDesign(_rings(0.01, 0.03, 0.1, 0.2)),
    "rings+random": CandidateDesign((*_rings(0.01, 0.02, 0.05, 0.1), Part(RANDOM, 0.05))),
    "null+random": CandidateDesign((Part(NULL, 0.02), Part(RANDOM, 0.05))),
    "error-ring-0.02": CandidateDesign((Part(RING, 0.02),), adapt=Adapt.ERROR, max_scale=5.0),
    "error-ring-0.01": CandidateDesign((Part(RING, 0.01),), adapt=Adapt.ERROR, max_scale=10.0),
    "turn-ring-0.02": CandidateDesign((Part(RING, 0.02),), adapt=Adapt.TURN, max_scale=5.0),
    "error-rings": CandidateDesign(_rings(0.01, 0.02, 0.05), adapt=Adapt.ERROR),
    "rings-m0.2": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.2),
    "rings-m0.4": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.4),
    "rings3-m0.2": CandidateDesign(_rings(0.02, 0.05, 0.1), margin_rad=0.2),
    "null-m0.2": CandidateDesign((Part(NULL, 0.02),), margin_rad=0.2),
    "rings-w0.1": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.4, limit_weight=0.1),
    "rings-w1": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.4, limit_weight=1.0),
    "rings-w10": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.4, limit_weight=10.0),
    "rings-w3": CandidateDesign(_rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.4, limit_weight=3.0),
    "rings-w1-m0.6": CandidateDesign(
        _rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.6, limit_weight=1.0
    ),
    "rings3-w1": CandidateDesign(_rings(0.02, 0.05, 0.1), margin_rad=0.4, limit_weight=1.0),
    "rings-w1-m0.2": CandidateDesign(
        _rings(0.01, 0.02, 0.05, 0.1), margin_rad=0.2, limit_weight=1.0
    ),
    # neighbours of the margin-and-charge designs: weights and margins around them
    **{
        f"rings-w{w:g}-m{m:g}": CandidateDesign(
            _rings(0.01, 0.02, 0.05, 0.1), margin_rad=m, limit_weight=w
        )
        for w, m in (
            (0.3, 0.6),
            (3.0, 0.6),
            (10.0, 0.6),
            (1.0, 0.8),
            (1.0, 1.0),
            (3.0, 0.8),
            (3.0, 1.0),
            (10.0, 0.8),
        )
    },
    "rings3-w1-m0.6": CandidateDesign(_rings(0.02, 0.05, 0.1), margin_rad=0.6, limit_weight=1.0),
    "rings3-w3-m0.8": CandidateDesign(_rings(0.02, 0.05, 0.1), margin_rad=0.8, limit_weight=3.0),
    "ring-0.1-w1-m0.6": CandidateDesign(_rings(0.1), margin_rad=0.6, limit_weight=1.0),
    "error-rings-w1-m0.6": CandidateDesign(
        _rings(0.01, 0.02, 0.05), adapt=Adapt.ERROR, margin_rad=0.6, limit_weight=1.0
    ),
    "null-multi-w1-m0.6": CandidateDesign(
        _rings(0.01, 0.02, 0.05, 0.1, sampling=NULL), margin_rad=0.6, limit_weight=1.0
    ),
}


def design(name: str) -> CandidateDesign:
    """The design of a name: a named one, a screened one, or a look-ahead of either."""
    if name in set(DesignName):
        return DESIGNS[DesignName(name)]
    if name.startswith("look"):  # look<depth>x<beam>:<base design>
        shape, _, base = name.partition(":")
        depth, beam = (int(v) for v in shape.removeprefix("look").split("x"))
        return dataclasses.replace(design(base), lookahead=depth, beam=beam)
    return SCREENED[name]


def path_specs(names: list[str]) -> dict[str, RunSpec]:
    specs: dict[str, RunSpec] = {}
    for name in names:
        if name in ("tuning", "heldout"):
            for p in tuning_family() if name == "tuning" else heldout_family():
                specs[p.name] = RunSpec(path=p.offsets.tolist())
        else:
            specs[name] = RunSpec(trajectory=name)
    return specs


def run_unit(design_name: str, spec: RunSpec, trials: range, out: Path, n_candidates: int) -> str:
    kin = FetchKinematics()
    weights = spec.weights()
    config = PlannerConfig(
        weights=weights, horizon=8, n_candidates=n_candidates, design=design(design_name)
    )
    r_tilde = spec.nominal(kin)
    rnd = trial_randomness(spec.seed, trials, spec.human_sigma(), len(r_tilde), n_candidates)
    started = time.process_time()
    result = run_closed_loop(kin, config, r_tilde, np.array(CARRY_POSTURE), rnd)
    np.savez(
        out.with_suffix(".tmp.npz"),
        cost_total=result.cost_total,
        cost_total_executed=result.cost_total_executed,
        ee_error_max=result.ee_error_max,
        saturated_fraction=result.saturated_fraction,
        plan_seconds=result.plan_seconds,
        cpu_seconds=np.array(time.process_time() - started),
    )
    os.replace(out.with_suffix(".tmp.npz"), out)
    return out.name


def family_of(path: str) -> str:
    """The group a path's results are pooled in: its family, or the path itself."""
    return path.rsplit("-", 1)[0] if path.startswith(("tuning-", "heldout-")) else path


def step_times(names: list[str], steps: int) -> dict[str, dict[str, float]]:
    """Each design's planning step for one robot (one trial, path B, this process): p50
    and p99 of ``steps`` steps, in µs."""
    spec = RunSpec(trajectory="B", n_points=steps + 1)
    kin = FetchKinematics()
    out = {}
    for name in names:
        config = PlannerConfig(weights=spec.weights(), horizon=8, design=design(name))
        r_tilde = spec.nominal(kin)
        rnd = trial_randomness(spec.seed, range(1), spec.human_sigma(), len(r_tilde), 12)
        run_closed_loop(kin, config, r_tilde, np.array(CARRY_POSTURE), rnd)  # warm
        step = run_closed_loop(kin, config, r_tilde, np.array(CARRY_POSTURE), rnd).plan_seconds
        out[name] = {
            "p50_us": float(np.median(step) * 1e6),
            "p99_us": float(np.quantile(step, 0.99) * 1e6),
        }
        print(f"  {name:22s} step p50 {out[name]['p50_us']:7.0f} µs  p99 "
              f"{out[name]['p99_us']:7.0f} µs", flush=True)  # fmt: skip
    return out


def _line(s: Any, tests: dict[str, Any]) -> str:
    diffs = "  ".join(
        f"Δ{ref} {t.mean:+7.1f} ± {t.ci95:6.1f} p={t.p_value:.2g}" for ref, t in tests.items()
    )
    return (
        f"{s.mean:8.1f} ± {s.ci95:6.1f}  med {s.median:7.1f}  p95 {s.p95:8.1f}  max {s.max:8.1f}"
        f"  >10cm {100 * s.over_10cm:4.0f} %  >20cm {100 * s.over_20cm:4.0f} %  sat "
        f"{100 * s.saturated:4.1f} %  {diffs}"
    )


def _markdown(
    groups: dict[str, dict[str, Any]], per_path: dict[str, dict[str, Any]], refs: list[str]
) -> list[str]:
    """The tables of docs/results.md: per group (a family pooled, or a paper path) and per
    path of the families."""
    head = (
        "| design | mean ± 95 % CI | median | p95 | max | > 10 cm | > 20 cm | saturated | "
        + " | ".join(f"− {r}: mean ± CI (signed-rank p)" for r in refs)
        + " | better / worse (p < 0.05) |"
    )
    lines = []
    for group, by_design in groups.items():
        lines += ["", f"**{group}** ({by_design['_note']})", "", head,
                  "|" + "---|" * (9 + len(refs))]  # fmt: skip
        for d, e in by_design.items():
            if d == "_note":
                continue
            s = e["summary"]
            tests = " | ".join(
                f"{t['mean']:+.1f} ± {t['ci95']:.1f} ({t['p_value']:.2g})"
                for t in (e["diff"][r] for r in refs)
            )
            tally = " ; ".join(f"{e['better'][r]} / {e['worse'][r]}" for r in refs)
            lines.append(
                f"| {d} | {s['mean']:.1f} ± {s['ci95']:.1f} | {s['median']:.1f} | "
                f"{s['p95']:.1f} | {s['max']:.1f} | {100 * s['over_10cm']:.1f} % | "
                f"{100 * s['over_20cm']:.1f} % | {100 * s['saturated']:.1f} % | {tests} | "
                f"{tally} |"
            )
    if per_path:
        designs = list(next(iter(per_path.values())))
        lines += [
            "",
            "Per path: mean ± 95 % CI (share of trials over 20 cm)",
            "",
            "| path | " + " | ".join(designs) + " |",
            "|" + "---|" * (1 + len(designs)),
        ]
        for path, by_design in per_path.items():
            cells = [
                f"{e['mean']:.0f} ± {e['ci95']:.0f} ({100 * e['over_20cm']:.0f} %)"
                for e in by_design.values()
            ]
            lines.append(f"| {path} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--designs", required=True, help="comma-separated design names")
    parser.add_argument("--paths", default="A,B", help="A, B, tuning, heldout, comma-separated")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--candidates", type=int, default=12)
    parser.add_argument("--chunk", type=int, default=25)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--against", default="paper,nullspace", help="the paired tests' references, comma-separated"
    )
    parser.add_argument("--accounting", default="cost_total", help="or cost_total_executed")
    parser.add_argument("--out", default="results/design_study")
    parser.add_argument("--json", help="also write the summaries to this file")
    parser.add_argument("--markdown", help="also write the tables to this file")
    parser.add_argument(
        "--step-time", type=int, default=0, help="also time this many steps of one robot on B"
    )
    args = parser.parse_args()
    names = [d.strip() for d in args.designs.split(",") if d.strip()]
    refs = [d.strip() for d in args.against.split(",") if d.strip()]
    names += [r for r in refs if r not in names]
    specs = path_specs([p.strip() for p in args.paths.split(",") if p.strip()])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    chunks = [range(i, min(i + args.chunk, args.trials)) for i in range(0, args.trials, args.chunk)]

    def unit(d: str, p: str, c: range) -> Path:
        return out / f"{d}__{p}__n{args.candidates}__{c.start:04d}-{c.stop:04d}.npz"

    todo = [(d, p, c) for p in specs for d in names for c in chunks if not unit(d, p, c).exists()]
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [
            pool.submit(run_unit, d, specs[p], c, unit(d, p, c), args.candidates)
            for d, p, c in todo
        ]
        for i, future in enumerate(futures, 1):
            done = future.result()
            print(f"[{i}/{len(todo)}] {done} {time.perf_counter() - started:.0f} s", flush=True)
    cpu = {d: 0.0 for d in names}
    data: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for p in specs:
        data[p] = {}
        for d in names:
            loaded = [np.load(unit(d, p, c)) for c in chunks]
            cpu[d] += sum(float(f["cpu_seconds"]) for f in loaded)
            data[p][d] = {k: np.concatenate([np.atleast_1d(f[k]) for f in loaded]) for k in KEYS}
    summaries: dict[str, Any] = {"per_path": {}, "groups": {}, "cpu_seconds": cpu}
    groups: dict[str, list[str]] = {}
    for p in specs:
        groups.setdefault(family_of(p), []).append(p)
        print(f"\n{p} ({args.trials} paired trials, {args.accounting})")
        for d in names:
            arrays = data[p][d]
            s = outcome_summary(
                arrays[args.accounting], arrays["ee_error_max"], arrays["saturated_fraction"]
            )
            tests = {r: paired_signed_rank(arrays[args.accounting], data[p][r][args.accounting])
                     for r in refs}  # fmt: skip
            summaries["per_path"].setdefault(p, {})[d] = {
                **s._asdict(),
                "diff": {r: t._asdict() for r, t in tests.items()},
            }
            print(f"  {d:22s} {_line(s, tests)}", flush=True)
    for group, paths in groups.items():
        note = f"{len(paths)} path(s) × {args.trials} paired trials, pooled"
        print(f"\n== {group} ({note}, {args.accounting})")
        summaries["groups"][group] = {"_note": note}
        for d in names:
            pooled = {k: np.concatenate([data[p][d][k] for p in paths]) for k in KEYS}
            s = outcome_summary(
                pooled[args.accounting], pooled["ee_error_max"], pooled["saturated_fraction"]
            )
            tests = {
                r: paired_signed_rank(
                    pooled[args.accounting],
                    np.concatenate([data[p][r][args.accounting] for p in paths]),
                )
                for r in refs
            }
            per_test = {r: [summaries["per_path"][p][d]["diff"][r] for p in paths] for r in refs}
            better = {r: sum(t["p_value"] < 0.05 and t["mean"] < 0 for t in ts)
                      for r, ts in per_test.items()}  # fmt: skip
            worse = {r: sum(t["p_value"] < 0.05 and t["mean"] > 0 for t in ts)
                     for r, ts in per_test.items()}  # fmt: skip
            summaries["groups"][group][d] = {
                "summary": s._asdict(),
                "diff": {r: t._asdict() for r, t in tests.items()},
                "better": better,
                "worse": worse,
            }
            tally = "  ".join(f"vs {r}: {better[r]} better {worse[r]} worse" for r in refs)
            print(f"  {d:22s} {_line(s, tests)}  {tally}", flush=True)
    print("\nCPU seconds of the units, per design: "
          + ", ".join(f"{d} {c:.0f}" for d, c in cpu.items())
          + f"; total {sum(cpu.values()):.0f}")  # fmt: skip
    if args.step_time:
        print(f"\nOne robot's planning step ({args.step_time} steps of B, this process)")
        summaries["step_time"] = step_times(names, args.step_time)
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=2))
    if args.markdown:
        family_paths = {p: v for p, v in summaries["per_path"].items() if family_of(p) != p}
        Path(args.markdown).write_text(
            "\n".join(_markdown(summaries["groups"], family_paths, refs)) + "\n"
        )


if __name__ == "__main__":
    main()
