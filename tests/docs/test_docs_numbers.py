"""Numbers the documentation quotes come from runs, re-run here (issue 21): a claim that no
longer holds fails a test instead of staying in the docs."""

import re
from pathlib import Path

import pytest

from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.studies.reproduction import _retreat

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.mark.slow
def test_the_quoted_retreat_times_are_the_runs():
    text = (DOCS / "reproduction.md").read_text()
    found = re.search(r"reach the tolerance at ([0-9.]+) s and ([0-9.]+) s", text)
    assert found, "the retreat sentence is gone from docs/reproduction.md"
    quoted = [float(v) for v in found.groups()]
    case2 = load_scenario("paper-case2").with_jacobian("mono_desired")
    for dz, value in zip((3.0, 6.0), quoted, strict=True):
        run = simulate(_retreat(case2, dz))
        assert run.status.label == "converging"  # judged by its rate, not run to the end
        assert run.time_to_tolerance == pytest.approx(value, abs=0.05)


@pytest.mark.slow
def test_the_quoted_adaptive_gain_times_are_the_runs():
    """docs/laws.md's table of paper-case2's times to tolerance: the constant gain, ViSP's
    adaptive gain at ||J^+ e||_inf (the default) and at the image error, per Jacobian choice."""
    text = (DOCS / "laws.md").read_text()
    rows = re.findall(r"^\| `(\w+)` \| ([0-9.]+) s \| ([0-9.]+) s \| ([0-9.]+) s \|$", text, re.M)
    assert {row[0] for row in rows} == {
        "stereo", "mono_desired", "mono_current", "mono_mean", "mono_estimated"
    }, "the adaptive-gain table is gone from docs/laws.md"  # fmt: skip
    visp = {"at_zero": 4.0, "at_infinity": 0.4, "slope_at_zero": 30.0}
    for kind, *quoted in rows:
        scenario = load_scenario("paper-case2").with_jacobian(kind)
        variants = (
            scenario,
            scenario.with_overrides({"controller.adaptive_gain": visp}),
            scenario.with_overrides(
                {"controller.adaptive_gain": {**visp, "argument": "image_error"}}
            ),
        )
        for variant, value in zip(variants, quoted, strict=True):
            run = simulate(variant)
            assert run.time_to_tolerance == pytest.approx(float(value), abs=1e-6), kind
