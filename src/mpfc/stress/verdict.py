"""The verdict of ``mpfc stress``: every row's figures against its stated target, PASS or MISSED.

Each row has the targets :mod:`mpfc.stress` states (and the reliability guide): R2 no crash, every
status typed, >= 99 % of the feasible starts at the path's end (with the approach mode: >= 99 % of
the near and >= 95 % of the far ones; without it, where it applies, every miss reported stalled or
failed), every start outside the state bounds judged at step 0; R3 no crash and no silent
violation; R4 no crash, no non-finite input applied, a fallback in every failed step, >= 99 % of the
bursts recovered within 2 steps, no poisoning; R5 every NaN/Inf site caught; R6 every malformed
file refused in one line; R7 every step over its cap flagged. A target on every one of some
runs or steps holds when there are none (no miss to report: ``0/0``); a check on what runs achieve
with nothing to count (no far start among the runs) is ``n/a``: it neither passes nor misses. A line of the table is one row and back-end: PASS when every check passed, MISSED when one
did not (the line shows the first one missed), ``n/a`` when the row's headline check had nothing
to count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["MISSED", "PASS", "UNJUDGED", "Check", "Target", "judge", "verdict_table"]

PASS, MISSED, UNJUDGED = "PASS", "MISSED", "n/a"


@dataclass(frozen=True)
class Target:
    """One stated target: a fraction ``figure`` of the row's figures at least ``at_least``, or a count at most ``at_most``.

    ``of`` names the figure that counts what the fraction is of (shown as ``k/n``). ``every``: the
    target says every one of them (every miss reported, every step over its cap flagged), so that
    it holds when there are none (``0/0``); a target on what a run achieves (starts that reached
    the end) has nothing to judge then (``n/a``).
    """

    figure: str
    label: str
    at_least: float | None = None
    at_most: int | None = None
    of: str | None = None
    every: bool = False

    def text(self) -> str:
        """The target as a person reads it (``>= 99 %``, ``0``)."""
        if self.at_least is not None:
            return f">= {100 * self.at_least:g} %" if self.at_least < 1 else "100 %"
        return f"<= {self.at_most}" if self.at_most else "0"


@dataclass(frozen=True)
class Check:
    """One target checked on one row and back-end: the figure's value, as shown, and whether it passed (None: n/a)."""

    target: Target
    value: float | None
    shown: str
    passed: bool | None

    def record(self) -> dict[str, Any]:
        """The check as a JSON-ready dict."""
        return {"figure": self.target.figure, "label": self.target.label, "value": self.value, "shown": self.shown,
                "target": self.target.text(), "passed": self.passed}


def _check(t: Target, figures: dict[str, Any]) -> Check:
    v = figures.get(t.figure)
    if v is None and t.every and t.of is not None and figures.get(t.of) == 0:
        return Check(t, None, "0/0", True)
    if v is None:
        return Check(t, None, "n/a", None)
    if t.at_least is not None:
        n = figures.get(t.of) if t.of else None
        shown = f"{round(v * n)}/{n}" if isinstance(n, int) and n > 0 else f"{100 * v:.4g} %"
        # a fraction of whole counts: compare the count, so that 99/100 meets 99 % exactly
        ok = round(v * n) >= t.at_least * n - 1e-9 if isinstance(n, int) and n > 0 else v >= t.at_least - 1e-12
        return Check(t, float(v), shown, bool(ok))
    shown = str(v)
    if t.of is not None and figures.get(t.of) is not None:
        shown += f" of {figures[t.of]}"
    return Check(t, float(v), shown, bool(v <= (t.at_most or 0)))


_CRASHES = Target("crashes", "crashes", at_most=0)

#: The targets of each row, the headline first (R2's reach target depends on the approach mode).
TARGETS: dict[str, tuple[Target, ...]] = {
    "R2": (_CRASHES, Target("typed_statuses", "typed statuses", at_least=1.0, of="runs"),
           Target("outside_judged_at_step_0", "outside starts judged at step 0", at_least=1.0, of="outside_starts",
                  every=True)),
    "R3": (Target("silent_violations", "silent violations", at_most=0, of="violations"), _CRASHES),
    "R4": (Target("recovered_within_2_steps", "bursts recovered within 2 steps", at_least=0.99, of="bursts"),
           _CRASHES, Target("nonfinite_inputs_applied", "non-finite inputs applied", at_most=0),
           Target("fallback_in_failed_steps", "failed steps with a fallback", at_least=1.0, of="failed_steps",
                  every=True),
           Target("poisoned", "poisoned cold starts", at_most=0, of="poisoning_checks")),
    "R5": (Target("caught_fraction", "NaN/Inf sites caught before a solver call", at_least=1.0, of="checks"),),
    "R6": (Target("exit_2_one_line", "malformed files: exit 2, one line", at_least=1.0, of="cases"),),
    "R7": (Target("flagged", "steps over their cap flagged", at_least=1.0, of="over_budget", every=True), _CRASHES),
}

_REACH = {
    "+approach": (Target("near_reached_end", "near starts that reached the end", at_least=0.99, of="near_starts"),
                  Target("far_reached_end", "far starts that reached the end", at_least=0.95, of="far_starts")),
    "-approach": (Target("not_reached_reported_stalled_or_failed", "misses reported stalled or failed",
                         at_least=1.0, of="not_reached", every=True),),
    "": (Target("feasible_reached_end", "feasible starts that reached the end", at_least=0.99, of="feasible_starts"),),
}


def _targets(row: str, who: str) -> tuple[Target, ...]:
    if row != "R2":
        return TARGETS[row]
    mode = "+approach" if who.endswith("+approach") else "-approach" if who.endswith("-approach") else ""
    return _REACH[mode] + TARGETS["R2"]


def _r7_totals(per_cap: dict[str, Any]) -> dict[str, Any]:
    """R7's caps of one back-end in one: the steps over their caps, how many flagged, the caps that crashed."""
    ran = [c for c in per_cap.values() if "crash" not in c]
    over = sum(int(c["over_budget"]) for c in ran)
    flagged = sum(round(float(c["flagged"]) * int(c["over_budget"])) for c in ran if c["flagged"] is not None)
    return {"over_budget": over, "flagged": None if over == 0 else flagged / over, "crashes": len(per_cap) - len(ran)}


def _figures(row: str, figures: dict[str, Any]) -> dict[str, Any]:
    return _r7_totals(figures) if row == "R7" else figures


def judge(report: dict[str, Any]) -> dict[str, Any]:
    """Every row and back-end of ``report["rows"]`` against its targets.

    Returns ``{"verdict": "PASS" | "MISSED", "missed": lines missed, "lines": [...]}``, each line
    ``{"row", "who", "verdict", "checks": [Check.record(), ...]}``.
    """
    lines = []
    for row, per in report.get("rows", {}).items():
        for who, figures in per.items():
            checks = [_check(t, _figures(row, figures)) for t in _targets(row, who)]
            verdict = MISSED if any(c.passed is False for c in checks) else UNJUDGED if checks[0].passed is None else PASS
            lines.append({"row": row, "who": who, "verdict": verdict, "checks": [c.record() for c in checks]})
    missed = sum(ln["verdict"] == MISSED for ln in lines)
    return {"verdict": MISSED if missed else PASS, "missed": missed, "lines": lines}


def verdict_table(report: dict[str, Any], verdicts: dict[str, Any] | None = None) -> str:
    """The verdicts as a table a person reads: one line per row and back-end (row, back-end, key
    figure, target, verdict), then the overall verdict."""
    v = judge(report) if verdicts is None else verdicts
    cells = [("row", "back-end", "key figure", "target", "verdict")]
    for ln in v["lines"]:
        missed = [c for c in ln["checks"] if c["passed"] is False]
        key = missed[0] if missed else ln["checks"][0]
        more = f" (+{len(missed) - 1} more missed)" if len(missed) > 1 else ""
        cells.append((ln["row"], ln["who"], f"{key['label']}: {key['shown']}{more}", key["target"], ln["verdict"]))
    widths = [max(len(c[i]) for c in cells) for i in range(5)]
    out = ["  ".join(c[i].ljust(widths[i]) for i in range(5)).rstrip() for c in cells]
    count = {w: sum(ln["verdict"] == w for ln in v["lines"]) for w in (PASS, MISSED, UNJUDGED)}
    out.append(f"verdict: {v['verdict']} ({count[PASS]} passed, {count[MISSED]} missed, {count[UNJUDGED]} n/a "
               f"of {len(v['lines'])} lines)")
    return "\n".join(out)

