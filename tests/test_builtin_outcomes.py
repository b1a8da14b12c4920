"""The built-in scenarios' outcomes, pinned: every refactor must keep them (1e-9).

``tests/data/builtin_outcomes.json`` holds, for each built-in scenario and Jacobian choice, the
summary's status, steps, initial and final error norms and final camera pose. Regenerate it only
for a deliberate change of behaviour, and say why in the commit:

    .venv/bin/python tests/test_builtin_outcomes.py
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_ibvs.conventions import JacobianKind, Vision
from drake_ibvs.scenarios import builtin_scenarios, load_scenario
from drake_ibvs.simulation import simulate

PINNED = Path(__file__).resolve().parent / "data" / "builtin_outcomes.json"
NUMBERS = ("initial_error_norm", "final_error_norm", "final_p_OC", "final_rpy_OC")
# Rendered images differ between Drake/VTK builds by a fraction of a pixel: the rendered run is
# pinned to its status and steps, and its numbers to the quantisation bound of its features.
RENDERED_TOLERANCE = 1e-5  # m on the image plane (half a 20 um pixel), and m / rad of the pose


def runs():
    for name in builtin_scenarios():
        scenario = load_scenario(name)
        kinds = (
            [scenario.jacobian_kind]
            if scenario.vision_kind is Vision.RENDERED
            else list(JacobianKind)
        )
        for kind in kinds:
            yield f"{name}/{kind.value}", scenario.with_jacobian(kind)


def outcome(scenario) -> dict:
    summary = simulate(scenario).summary()
    return {key: summary[key] for key in ("status", "steps", *NUMBERS)}


def tiered_runs():
    # A rendered run takes about 20 s (Drake's renderer): the slow tier pins it.
    for key, scenario in runs():
        rendered = scenario.vision_kind is Vision.RENDERED
        yield pytest.param(key, scenario, id=key, marks=[pytest.mark.slow] if rendered else [])


@pytest.mark.parametrize("key, scenario", list(tiered_runs()))
def test_builtin_outcome_is_unchanged(key, scenario):
    expected = json.loads(PINNED.read_text())[key]
    actual = outcome(scenario)
    assert (actual["status"], actual["steps"]) == (expected["status"], expected["steps"])
    rendered = scenario.vision_kind is Vision.RENDERED
    for name in NUMBERS:
        np.testing.assert_allclose(
            actual[name],
            expected[name],
            rtol=0,
            atol=RENDERED_TOLERANCE if rendered else 1e-9,
            err_msg=name,
        )


if __name__ == "__main__":
    PINNED.write_text(json.dumps({key: outcome(s) for key, s in runs()}, indent=2) + "\n")
    print(f"wrote {PINNED}", file=sys.stderr)
