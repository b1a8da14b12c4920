"""The certified regions of attraction in report.md (issue 18): the radii of each Jacobian
choice beside the sampled 6-D basins, and what certificates can say about the paper's claim that
stereo converges from larger errors (``verdict``), from the numbers alone
(``studies.certificates`` runs them)."""

CLAIM = "Stereo converges from larger errors than monocular IBVS."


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
