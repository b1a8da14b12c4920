"""The certified regions of attraction in ``analyse`` (issue 18): one certificate per Jacobian
choice of paper-case2 beside the sampled 6-D basins, and what certificates can say about the
paper's claim that stereo converges from larger errors.

``certificate_study`` runs the certificates and their sampled checks (``analysis.json``'s
``certificates``); ``certificate_lines`` writes report.md's section from the numbers alone.
"""

import os

from drake_ibvs import geometry
from drake_ibvs.scenarios import load_scenario

JACOBIANS = ("stereo", "mono_desired", "mono_current", "mono_mean")
BUDGET_S = 120.0  # per certificate, the default run
# With --quick, a budget of boxes (the same report on any machine, however loaded) under a
# generous time cap.
BUDGET_S_QUICK = 600.0
MAX_BOXES_QUICK = 2000
CHECK_SAMPLES = 10_000
CHECK_SAMPLES_QUICK = 500
CLAIM = "Stereo converges from larger errors than monocular IBVS."


def certificate_study(
    scenario_name="paper-case2", jacobians=JACOBIANS, *, budget_s=BUDGET_S, max_boxes=None,
    check_samples=CHECK_SAMPLES, workers=None, progress=print,
) -> dict:  # fmt: skip
    """One certificate per Jacobian choice (``certify``), each with ``check_inside``."""
    from drake_ibvs.stability import certify_checks
    from drake_ibvs.stability.certify import certify

    workers = workers or min(2, os.cpu_count() or 1)
    rows = {}
    for kind in jacobians:
        progress(f"certificates: {scenario_name} [{kind}], budget {budget_s:g} s")
        scenario = load_scenario(scenario_name).with_jacobian(kind)
        c = certify(scenario, time_budget_s=budget_s, max_boxes=max_boxes, workers=workers)
        inside = certify_checks.check_inside(c, scenario, check_samples, workers=workers)
        initial = c.contains_errors(
            geometry.pose_vector(scenario.initial_error.GetDeterministicValue())[None]
        )
        rows[kind] = {
            "rho": c.rho,
            "translation_radius_m": c.translation_radius_m,
            "rotation_radius_deg": c.rotation_radius_deg,
            "boxes_checked": c.boxes_checked,
            "wall_time_s": c.wall_time_s,
            "limited_by": c.limited_by,
            "timed_out": c.timed_out,
            "sampled_rho": c.sampled_rho,
            "inside": inside,
            "initial_error_inside": bool(initial[0]),
        }
    return {
        "scenario": scenario_name,
        "budget_s": budget_s,
        "max_boxes": max_boxes,
        "rows": rows,
        "verdict": verdict(rows),
    }


def verdict(rows: dict) -> dict:
    """What the certified radii say about ``CLAIM``: a certificate is an inner bound, so a larger
    certified set supports the claim, a smaller one does not refute it."""
    if "stereo" not in rows or len(rows) < 2:
        return {"claim": CLAIM, "verdict": "not assessed", "evidence": "no monocular certificate"}
    stereo = rows["stereo"]
    others = {k: r for k, r in rows.items() if k != "stereo"}
    larger = [
        k for k, r in others.items()
        if r["translation_radius_m"] > stereo["translation_radius_m"]
        and r["rotation_radius_deg"] > stereo["rotation_radius_deg"]
    ]  # fmt: skip
    evidence = "; ".join(
        f"{k} {r['translation_radius_m'] * 1e3:.0f} mm / {r['rotation_radius_deg']:.1f} deg"
        for k, r in rows.items()
    )
    if not larger:
        text = (
            "supported"
            if all(
                r["translation_radius_m"] < stereo["translation_radius_m"] for r in others.values()
            )
            else "not decided"
        )
    else:
        text = "not supported by certificates"
    explanation = {
        "supported": "stereo's certified balls are the largest",
        "not decided": "no choice has both balls larger than stereo's, nor all smaller",
        "not supported by certificates": (
            f"{', '.join(larger)} certified larger translation and rotation balls than stereo; "
            "a certificate is an inner bound (its size also measures how tractable the proof "
            "is), so this does not refute the claim"
        ),
    }[text]
    return {"claim": CLAIM, "verdict": text, "evidence": f"{explanation} ({evidence})"}


def _budget_text(study: dict) -> str:
    boxes = study.get("max_boxes")
    text = f"{study['budget_s']:g} s"
    return text if boxes is None else f"at most {boxes} boxes or {text}"


def certificate_lines(study: dict, basins_6d: dict) -> list:
    """report.md's section: radii beside the sampled 6-D fractions, and the verdict."""
    if not study:
        return []
    groups = basins_6d.get("groups", {})
    lines = [
        "## Certified regions of attraction",
        "",
        f"A proof, not a sample: for each Jacobian choice of `{study['scenario']}`, a quadratic "
        "Lyapunov function V of the 50 ms step map and a level rho such that every state with "
        "0 < V <= rho keeps the loop defined and decreases V (`drake-ibvs certify`; validated "
        f"numerics, {_budget_text(study)} of search each). Radii: the largest pure translation "
        "and rotation inside the certified set. Checks: runs from random starts inside (every "
        "one must converge) and V's first step there (every one must decrease). Sampled: the "
        "6-D study's converged fraction (unbounded image), for comparison.",
        "",
        "| jacobian | rho | translation (mm) | rotation (deg) | boxes | search (s) | runs inside: failed | first step not decreasing | paper start inside | 6-D sampled converged |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for kind, r in study["rows"].items():
        sampled = groups.get(kind, {}).get("unbounded", {}).get("fraction", {}).get("converged")
        sampled_text = "-" if sampled is None else f"{sampled:.1%}"
        inside = r["inside"]
        lines.append(
            f"| {kind} | {r['rho']:.3g} | {r['translation_radius_m'] * 1e3:.1f} | "
            f"{r['rotation_radius_deg']:.2f} | {r['boxes_checked']} | {r['wall_time_s']:.0f} | "
            f"{inside['failed']} of {inside['samples']} | {inside['not_decreasing']} | "
            f"{'yes' if r['initial_error_inside'] else 'no'} | {sampled_text} |"
        )
    v = study["verdict"]
    lines += [
        "",
        f'On the claim "{v["claim"]}": **{v["verdict"]}**. {v["evidence"]}.',
        "",
    ]
    return lines
