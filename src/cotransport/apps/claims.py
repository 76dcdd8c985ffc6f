"""The paper's claims about its experiments (Section V), checked on a Table I sweep.

Every algorithm meets the same humans (trial i draws from (seed, i) in every cell), so
comparisons are paired: the per-trial difference, its mean and 95 % CI (1.96·std/√n), and
beside it the Wilcoxon signed-rank test (apps.stats), which the heavy tails do not dominate.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from cotransport.apps.experiments import Sweep, unit_name
from cotransport.apps.stats import paired_signed_rank
from cotransport.spec import Cell, Reference

#: Table I's significance marks: † on NPO-HU, ‡ on PO-NHU, by (cell, Q, q).
DAGGER = {
    ("A_P", 1000.0, 0.4),
    ("B_P", 1000.0, 0.4), ("B_P", 1000.0, 0.7), ("B_P", 500.0, 0.4), ("B_P", 500.0, 0.7),
    ("A_N", 1000.0, 0.4), ("A_N", 1000.0, 0.7),
    ("B_N", 1000.0, 0.4), ("B_N", 1000.0, 0.7), ("B_N", 500.0, 0.7),
}  # fmt: skip
DOUBLE_DAGGER = {
    ("B_P", 1000.0, 0.7), ("B_P", 500.0, 0.7),
    ("A_N", 1000.0, 0.7),
    ("B_N", 1000.0, 0.7), ("B_N", 500.0, 0.7),
}  # fmt: skip
#: "Towards the end of the trajectory": its last fifth, against the four fifths before.
LATE_FRACTION = 0.2
#: Our reading of "explode": the late per-step cost more than twice the earlier one.
EXPLODES = 2.0

ALGORITHMS = ("PO-HU", "pPO-HU", "NPO-HU", "PO-NHU")


class Claim(NamedTuple):
    text: str  # the claim, in the paper's words where it has them
    status: str  # "held", "not held", "partly held (k of n)", or "not checked"
    evidence: list[str]  # one line per piece of evidence


#: a − b over paired trials: the t-interval of the mean and the signed-rank test.
paired = paired_signed_rank


def _status(held: int, of: int) -> str:
    if of == 0:
        return "not checked"
    return "held" if held == of else "not held" if held == 0 else f"partly held ({held} of {of})"


def check_claims(
    sweep: Sweep, units: dict[str, dict[str, Any]], key: str = "cost_total"
) -> list[Claim]:
    """The claims of the paper's Section V against the sweep's ``key`` (the paper's
    accounting by default); a claim the sweep has no data for is "not checked"."""

    def cost(cell: Cell, algorithm: str, what: str = key) -> np.ndarray:
        return np.concatenate([units[unit_name(cell, algorithm, t)][what] for t in sweep.chunks()])

    algs = {a.value for a in sweep.run.algorithms}
    cells = [(c, _key(c)) for c in sweep.cells]
    claims = []

    if {"PO-HU", "NPO-HU", "PO-NHU"} <= algs:
        lowest, lines = 0, []
        for cell, name in cells:
            means = {a: float(cost(cell, a).mean()) for a in ALGORITHMS if a in algs}
            lowest += min(means, key=means.__getitem__) == "PO-HU"
            diffs = [
                f"− {a} {paired(cost(cell, 'PO-HU'), cost(cell, a))}" for a in means if a != "PO-HU"
            ]
            lines.append(f"{_name(name)}: PO-HU {'; '.join(diffs)}")
        claims.append(
            Claim(
                "PO-HU has the lowest C_total in every cell (Table I)",
                _status(lowest, len(cells)),
                lines,
            )
        )

    if {"PO-HU", "pPO-HU", "NPO-HU", "PO-NHU"} <= algs:
        between, lines = 0, []
        for cell, name in cells:
            po, ppo = cost(cell, "PO-HU"), cost(cell, "pPO-HU")
            gap = paired(ppo, po)
            against = [paired(ppo, cost(cell, a)) for a in ("NPO-HU", "PO-NHU")]
            ok = gap.mean >= 0 and all(b.mean < 0 for b in against)
            between += ok
            lines.append(
                f"{_name(name)}: pPO-HU − PO-HU {gap}, − NPO-HU {against[0]}, − PO-NHU {against[1]}"
            )
        claims.append(
            Claim(
                "pPO-HU performs better than NPO-HU and PO-NHU, with a small gap to PO-HU",
                _status(between, len(cells)),
                lines,
            )
        )

    for baseline, marks, sign in (("NPO-HU", DAGGER, "†"), ("PO-NHU", DOUBLE_DAGGER, "‡")):
        if {"PO-HU", baseline} <= algs:
            tests = {n: paired(cost(c, "PO-HU"), cost(c, baseline)) for c, n in cells}
            marked = [n for c, n in cells if _paper_key(c) in marks]
            unmarked = [n for c, n in cells if _paper_key(c) not in marks]
            significant = sum(tests[n].below for n in marked)
            ranked = sum(tests[n].ranks_below for n in marked)
            claims.append(
                Claim(
                    f"PO-HU is significantly better than {baseline} where Table I marks {sign}",
                    _status(significant, len(marked)),
                    [
                        f"{significant} of the {len(marked)} marked cells have a paired CI "
                        f"below 0; {sum(tests[n].below for n in unmarked)} of the "
                        f"{len(unmarked)} unmarked ones do too",
                        f"by the signed-rank test (p < 0.05): {ranked} of the {len(marked)} "
                        f"marked cells, {sum(tests[n].ranks_below for n in unmarked)} of the "
                        f"{len(unmarked)} unmarked",
                    ],
                )
            )

    if {"PO-HU", "NPO-HU", "PO-NHU"} <= algs:
        npo = [paired(cost(c, "PO-HU"), cost(c, "NPO-HU")) for c, _ in cells]
        pon = [paired(cost(c, "PO-HU"), cost(c, "PO-NHU")) for c, _ in cells]
        claims.append(
            Claim(
                "pose optimization has a greater impact on the total cost than the "
                "characterization of human uncertainty (fewer significant PO-NHU entries)",
                _status(int(sum(t.below for t in npo) > sum(t.below for t in pon)), 1),
                [
                    f"significant differences: against NPO-HU in {sum(t.below for t in npo)} "
                    f"cells, against PO-NHU in {sum(t.below for t in pon)}; by the signed-rank "
                    f"test {sum(t.ranks_below for t in npo)} and "
                    f"{sum(t.ranks_below for t in pon)}"
                ],
            )
        )

    pairs = [
        (c, n, m)
        for c, n in cells
        for m, _ in cells
        if c.spec.reference is Reference.NOMINAL
        and m.spec.reference is Reference.PREDICTED
        and (m.spec.trajectory, m.spec.Q, m.spec.q) == (c.spec.trajectory, c.spec.Q, c.spec.q)
    ]
    if pairs:
        better, lines = 0, []
        for nominal, name, predicted in pairs:
            for a in sorted(algs, key=ALGORITHMS.index):
                d = paired(cost(nominal, a), cost(predicted, a))
                better += d.mean < 0
                if a == "PO-HU":
                    lines.append(f"{_name(name)} − {predicted.name}, PO-HU: {d}")
        claims.append(
            Claim(
                "the robot performs better with the nominal reference than with the predicted "
                "one, especially on B",
                _status(better, len(pairs) * len(algs)),
                lines,
            )
        )

    figure = sweep.figure_cell()
    if figure is not None and figure.paper_name == "A_N" and {"PO-HU", "NPO-HU"} <= algs:
        ratios = {}
        for a in ("PO-HU", "NPO-HU"):
            per_step = cost(figure, a, "step_cost").mean(axis=0)
            cut = round(len(per_step) * (1 - LATE_FRACTION))
            ratios[a] = float(per_step[cut:].mean() / per_step[:cut].mean())
        explodes = ratios["NPO-HU"] > EXPLODES and ratios["PO-HU"] <= EXPLODES
        claims.append(
            Claim(
                f"towards the end of {figure.name} (Q = 1000·I, q = 0.4) the costs of NPO-HU "
                "explode, "
                "those with pose optimization remain stable (Fig. 4)",
                _status(int(explodes), 1),
                [
                    f"mean cost per step over the last fifth / over the four fifths before: "
                    f"NPO-HU {ratios['NPO-HU']:.2f}, PO-HU {ratios['PO-HU']:.2f} "
                    f"(explodes: more than {EXPLODES:g})"
                ],
            )
        )
    return claims


def _key(cell: Cell) -> tuple[str, float | None, float]:
    """(cell, Q, q) as Table I names it (Q None: a matrix, which Table I has not)."""
    Q = cell.spec.Q
    return cell.name, Q if isinstance(Q, float) else None, cell.spec.q


def _paper_key(cell: Cell) -> tuple[str, float | None, float]:
    """(the paper's row, Q, q): where Table I's marks are looked up (``slalom_N`` stands in
    for ``A_N``)."""
    _, Q, q = _key(cell)
    return cell.paper_name, Q, q


def _name(key: tuple[str, float | None, float]) -> str:
    Q = "a matrix" if key[1] is None else f"{key[1]:g}"
    return f"{key[0]}, Q = {Q}, q = {key[2]:g}"


def markdown(claims: list[Claim]) -> list[str]:
    lines = ["## Claims", ""]
    for claim in claims:
        lines.append(f"- **{claim.status}**: {claim.text}.")
        lines += [f"  - {line}" for line in claim.evidence]
    return lines
