"""The certified regions of attraction in ``analyse`` (issue 18): one certificate per Jacobian
choice of paper-case2 (``certify``) with its sampled checks; ``analysis.json``'s
``certificates``. The report's section and the verdict are
``reporting.certificate_report``'s."""

import os

from drake_ibvs import geometry
from drake_ibvs.reporting.certificate_report import verdict
from drake_ibvs.scenarios import load_scenario

JACOBIANS = ("stereo", "mono_desired", "mono_current", "mono_mean")
BUDGET_S = 120.0  # per certificate, the default run
# With --quick, a budget of boxes (the same report on any machine, however loaded) under a
# generous time cap.
BUDGET_S_QUICK = 600.0
MAX_BOXES_QUICK = 2000
CHECK_SAMPLES = 10_000
CHECK_SAMPLES_QUICK = 500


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
