"""Shared fixtures: the built-in scenarios, loaded once per test session."""

import pytest

from drake_ibvs.scenarios import load_scenario

# A short valid scenario (2 s): the base of the field-validation and CLI tests.
VALID_SCENARIO_YAML = """
camera: {focal_length: 0.016, baseline: 0.130}
target: {points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}
desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}
initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}
controller: {jacobian: stereo, gain: 1.0, period: 0.05, latency_periods: 0}
robot: free_camera
duration: 2.0
"""


@pytest.fixture(scope="session")
def case1():
    return load_scenario("paper-case1")


@pytest.fixture(scope="session")
def case2():
    return load_scenario("paper-case2")


@pytest.fixture(scope="session")
def experiment():
    return load_scenario("paper-experiment")


@pytest.fixture
def valid_yaml():
    return VALID_SCENARIO_YAML


# ---- hypothesis profiles: HYPOTHESIS_PROFILE=ci (default) or thorough ----------------------------
# max_examples is per test (hypothesis's default 100 in ci); the scenario fuzz test runs
# FUZZ_FACTOR times as many (tests/scenarios/test_scenario_fuzz.py): 2000 in ci, 20000 with thorough.
import os  # noqa: E402

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=100, deadline=None)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
