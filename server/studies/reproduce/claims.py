"""The paper's four claims, checked on the finished cases: :class:`Claim` and :func:`check_claims`.

1. the proposed law has a lower steady-state RMSE than both baselines
   (q [deg] and dq [deg/s], per joint and overall); 2. it transmits less
   (transmission [%]); 3. no run leaves its limits (q, dq, u); 4. its
   minimum inter-event time equals the monitoring period h [s]. Each verdict
   is ``true``, ``false`` or ``not checked``, with the numbers behind it and,
   when not true, why.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from server.schema.units import as_float, fmt, fmt_list, fmt_ms, is_finite
from server.studies.reproduce.cases import Case, _rms, _violations

#: What each of the paper's four claims states, in a few words (the claim's ``text`` has the details).
CLAIM_STATEMENTS: dict[int, str] = {
    1: "the proposed law has a lower steady-state RMSE than both baselines, q and dq, per joint and overall",
    2: "the proposed law transmits less (lower transmission %) than both baselines",
    3: "no constraint violation (q, dq, u) for any method, iiwa and FR3",
    4: "MIET = h: the proposed law's minimum inter-event time equals the monitoring period",
}

TRUE, FALSE, NOT_CHECKED = "true", "false", "not checked"


@dataclass
class Claim:
    """One of the paper's claims: ``verdict`` is ``true``, ``false`` or ``not checked``."""

    number: int
    text: str
    verdict: str
    lines: list[str] = field(default_factory=list)
    why: str = ""

    @property
    def statement(self) -> str:
        """The claim in a few words (:data:`CLAIM_STATEMENTS`; the full :attr:`text` otherwise)."""
        return CLAIM_STATEMENTS.get(self.number, self.text)

    def line(self) -> str:
        """One line for a terminal: the claim's number, what it states, its verdict and, unless true, why.

        ``claim 3 (no constraint violation (q, dq, u) for any method, iiwa and FR3): false; why: wang2022 ...``
        """
        out = f"claim {self.number} ({self.statement}): {self.verdict}"
        return out + (f"; why: {self.why}" if self.why and self.verdict != TRUE else "")


def _joint_compare(ours: Sequence[Any], theirs: Sequence[Any]) -> tuple[bool | None, list[int]]:
    """(ours lower on every joint, joints where not); None when a value is undefined."""
    a, b = [as_float(v) for v in ours], [as_float(v) for v in theirs]
    if not a or len(a) != len(b) or not all(math.isfinite(v) for v in a + b):
        return None, []
    worse = [j for j in range(len(a)) if not a[j] < b[j]]
    return not worse, worse


def _claim_rmse(prop: Case | None, bases: list[Case], missing: list[Case]) -> Claim:
    text = (
        "The proposed law has a lower steady-state RMSE (t >= T) than both baselines: "
        "position (deg) and velocity (deg/s), per joint (every joint) and overall (RMS over the joints)"
    )
    claim = Claim(1, text, NOT_CHECKED)
    if not _comparable(claim, prop, bases, missing):
        return claim
    pm = prop.metrics
    results: list[bool] = []
    fails: list[str] = []
    for b in bases:
        bm = b.metrics
        for key, unit, what in (("rmse_q_deg", "deg", "position"), ("rmse_dq_deg_s", "deg/s", "velocity")):
            ok, worse = _joint_compare(pm[key], bm[key])
            if ok is None:
                claim.lines.append(f"against {b.method}: {what} RMSE undefined (a run ends before T)")
                claim.why = "an RMSE is undefined: a run ends before T = 4 s"
                return claim
            n = len(pm[key])
            line = f"against {b.method}, {what} per joint [{unit}]: ours [{fmt_list(pm[key])}] vs [{fmt_list(bm[key])}]: "
            if ok:
                line += f"lower on all {n} joints: true"
            else:
                w = ", ".join(f"j{j + 1} ({fmt(pm[key][j])} vs {fmt(bm[key][j])})" for j in worse)
                line += f"lower on {n - len(worse)} of {n}; not on {w}: false"
                fails.append(f"{what} RMSE not lower than {b.method} on {len(worse)} joint(s) ({w})")
            claim.lines.append(line)
            results.append(ok)
            ra, rb = _rms(pm[key]), _rms(bm[key])
            low = ra < rb
            claim.lines.append(
                f"against {b.method}, {what} overall (RMS over the joints) [{unit}]: "
                f"ours {fmt(ra)} vs {fmt(rb)}: {'true' if low else 'false'}"
            )
            results.append(low)
            if not low:
                fails.append(f"overall {what} RMSE {fmt(ra)} {unit} is not below {b.method}'s {fmt(rb)}")
    return _conclude(claim, results, fails, prop, bases, missing)


def _comparable(claim: Claim, prop: Case | None, bases: list[Case], missing: list[Case]) -> bool:
    """Whether a claim against the baselines can be checked; if not, ``claim.why`` says why."""
    if prop is None or not prop.ok:
        claim.why = "the proposed run (iiwa14_paper) did not run"
        return False
    if not bases:
        claim.why = "no baseline run: " + "; ".join(f"{c.preset} {c.status}" for c in missing)
        return False
    return True


def _conclude(claim: Claim, results: list[bool], fails: list[str], prop: Case, bases: list[Case], missing: list[Case]) -> Claim:
    """The verdict of a claim against the baselines, what was not checked, and why it fails."""
    claim.verdict = TRUE if all(results) else FALSE
    if missing:
        claim.lines.append("not checked against: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    if fails:
        claim.why = "; ".join(fails + _context(prop, [b for b in bases if any(b.method in f for f in fails)]))
    return claim


def _context(prop: Case, winners: list[Case]) -> list[str]:
    """What the numbers say about a baseline that beats the proposed law on a claim."""
    out = []
    for b in winners:
        m = b.metrics
        tx = as_float(m["transmission_pct"])
        if tx >= 99.0:
            out.append(
                f"{b.method} updates its command at {tx:.1f} % of the base samples: in effect a "
                f"continuously updated controller, against the proposed law's {as_float(prop.metrics['transmission_pct']):.2f} %"
            )
        viol = _violations(m)
        if viol:
            v = m["violations"]
            out.append(f"{b.method} meanwhile leaves its limits (q {v['q']}, dq {v['dq']}, u {v['u']} samples; claim 3)")
    return out


def _claim_transmission(prop: Case | None, bases: list[Case], missing: list[Case]) -> Claim:
    claim = Claim(
        2, "The proposed law transmits less (lower transmission %, events / base samples) than both baselines", NOT_CHECKED
    )
    if not _comparable(claim, prop, bases, missing):
        return claim
    pt = as_float(prop.metrics["transmission_pct"])
    results, fails = [], []
    for b in bases:
        bt = as_float(b.metrics["transmission_pct"])
        low = pt < bt
        base = "" if b.dt_s == prop.dt_s else f" (base samples differ: dt {b.dt_s:g} s vs {prop.dt_s:g} s)"
        claim.lines.append(f"against {b.method}: ours {pt:.2f} % vs {bt:.2f} %{base}: {'true' if low else 'false'}")
        results.append(low)
        if not low:
            fails.append(f"{b.method} transmits {bt:.2f} %, not more than the proposed {pt:.2f} %")
    return _conclude(claim, results, fails, prop, bases, missing)


def _claim_violations(cases: Sequence[Case]) -> Claim:
    claim = Claim(3, "No constraint violation (q, dq, u) for any method, iiwa and FR3", NOT_CHECKED)
    ran = [c for c in cases if c.ok]
    if not ran:
        claim.why = "no run finished"
        return claim
    fails = []
    for c in ran:
        v = c.metrics["violations"]
        bad = {k: int(v[k]) for k in ("q", "dq", "u") if int(v[k])}
        line = f"{c.method}: q {int(v['q'])}, dq {int(v['dq'])}, u {int(v['u'])} violation samples"
        if bad:
            times = c.metrics.get("violation_times", {})
            spans = []
            for k in bad:
                tk = times.get(k) or {}
                if tk.get("first_s") is not None:
                    spans.append(f"{k} from {tk['first_s']:.4g} s to {tk['last_s']:.4g} s")
            n = int(c.metrics.get("samples") or 0)
            share = f" (up to {100 * max(bad.values()) / n:.1f} % of the samples)" if n else ""
            fails.append(
                f"{c.method} leaves its limits: "
                + ", ".join(f"{k} at {n_} samples" for k, n_ in bad.items())
                + share
                + (f" ({'; '.join(spans)})" if spans else "")
            )
            line += ": false"
        else:
            line += ": true"
        claim.lines.append(line)
    missing = [c for c in cases if not c.ok]
    if missing:
        claim.lines.append("not checked: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    claim.verdict = FALSE if fails else TRUE
    claim.why = "; ".join(fails)
    return claim


def _claim_miet(cases: Sequence[Case]) -> Claim:
    claim = Claim(
        4,
        "MIET = h for the proposed law: the minimum inter-event time equals the monitoring period h "
        "(iiwa14_paper and the FR3 cases)",
        NOT_CHECKED,
    )
    runs = [c for c in cases if c.role == "proposed"]
    ran = [c for c in runs if c.ok]
    if not ran:
        claim.why = "no run of the proposed law finished"
        return claim
    fails = []
    noise_free = False
    for c in ran:
        miet = c.metrics.get("iet_min_s")
        tol = 0.5 * c.dt_s if math.isfinite(c.dt_s) else 1e-9
        if not is_finite(miet):
            claim.lines.append(f"{c.method}: fewer than two events, no inter-event time: false")
            fails.append(f"{c.method} has fewer than two events")
            continue
        eq = abs(float(miet) - c.h_s) <= tol
        claim.lines.append(f"{c.method}: min IET {fmt_ms(miet)} ms, h = {fmt_ms(c.h_s)} ms: {'true' if eq else 'false'}")
        if not eq:
            if float(miet) > c.h_s:
                why = f"{c.method}: min IET {fmt_ms(miet)} ms = {float(miet) / c.h_s:.3g} h > h"
                if c.family == "fr3" and not c.noise:
                    noise_free = True
            else:
                why = f"{c.method}: min IET {fmt_ms(miet)} ms < h = {fmt_ms(c.h_s)} ms: events closer than h (a fault of the trigger)"
            fails.append(why)
    missing = [c for c in runs if not c.ok]
    if missing:
        claim.lines.append("not checked: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    claim.verdict = FALSE if fails else TRUE
    above = [c for c in ran if is_finite(c.metrics.get("iet_min_s")) and float(c.metrics["iet_min_s"]) > c.h_s + 0.5 * c.dt_s]
    below = [c for c in ran if is_finite(c.metrics.get("iet_min_s")) and float(c.metrics["iet_min_s"]) < c.h_s - 0.5 * c.dt_s]
    if above:
        fails.append(
            "where MIET > h the trigger never fired at two consecutive monitoring instants"
            + ("" if below else "; MIET >= h, the theorem's guarantee, holds in every run")
        )
    if noise_free:
        fails.append(
            "the robot's MIET = h on the FR3 comes with its sensor noise, which these runs do not model (paper-map §7, item 6)"
        )
    claim.why = "; ".join(fails)
    return claim


def check_claims(cases: Sequence[Case]) -> list[Claim]:
    """The paper's four claims, each ``true`` / ``false`` / ``not checked``, with the numbers.

    1. the proposed law (``method == "proposed"``) has a lower steady-state
       RMSE than every baseline run, of q and of dq, on every joint and in
       the RMS over the joints; 2. it has a lower transmission %; 3. no run
       violates a limit (``metrics["violations"]`` q, dq, u all zero); 4. for
       every run of the proposed law, ``iet_min_s`` equals ``h_s`` to within
       half a base period. Cases that did not run are listed, not counted;
       claims 1 and 2 are ``not checked`` without a baseline.
    """
    prop = next((c for c in cases if c.family == "iiwa" and c.role == "proposed"), None)
    bases = [c for c in cases if c.family == "iiwa" and c.role == "baseline" and c.ok]
    missing = [c for c in cases if c.family == "iiwa" and c.role == "baseline" and not c.ok]
    return [
        _claim_rmse(prop, bases, missing),
        _claim_transmission(prop, bases, missing),
        _claim_violations(cases),
        _claim_miet(cases),
    ]
