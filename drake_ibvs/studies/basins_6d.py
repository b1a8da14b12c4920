"""The 6-D basin study: for each Jacobian choice and image (unbounded, finite sensor), the first
N feasible starts of one seeded stream of X_err uniform in ``STUDY_BOX`` (``stability.sweep_spec``),
run to their outcome (``stability.basins.run_sweep``); the fraction converged with its 95 % Wilson
interval, per size bin of the initial error too, and where stereo and mono_desired disagree, as
re-runnable scenarios. ``save_basin_study`` writes ``basins_6d.json`` and ``basins_6d_examples/``.

The box and the start check (``basins.start_statuses``) stay in ``stability``: the noisy 6-D study
(``stability.noisy_basins``) uses them too.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import Scenario, parse_scenario
from drake_ibvs.stability.basins import run_sweep, start_statuses
from drake_ibvs.stability.pool import default_workers, study_executor
from drake_ibvs.stability.sweep_result import wilson_interval
from drake_ibvs.stability.sweep_spec import (
    DEFAULT_BATCH,
    STUDY_BOX,
    SweepSpec,
    error_from_point,
    group_scenario,
)

# Not mono_estimated by default: it batches too, but each step refines a pose per sample (several
# times the other laws' cost per trajectory-step, analysis/benchmark_batch.py); pass it in
# ``jacobians``. The noisy study (``noisy_basins``) includes it.
STUDY_JACOBIANS = ("stereo", "mono_desired", "mono_current", "mono_mean")
# Bins of the initial error's size: |t| (m) and the rotation angle of R_err (deg).
TRANSLATION_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.6)
ROTATION_BINS = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)


def _sizes(points: np.ndarray) -> tuple:
    """(|t| in m, rotation angle in deg) of each point's X_err."""
    translation = np.linalg.norm(points[:, :3], axis=1)
    angles = np.array(
        [np.degrees(error_from_point(p).rotation().ToAngleAxis().angle()) for p in points]
    )
    return translation, angles


def _binned(values, edges, converged) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (values >= lo) & ((values < hi) | (hi == edges[-1]) & (values <= hi))
        n = int(np.count_nonzero(inside))
        x = int(np.count_nonzero(converged & inside))
        out.append({
            "range": [lo, hi],
            "feasible": n,
            "converged": x / n if n else None,
            "interval_95": wilson_interval(x, n),
        })  # fmt: skip
    return out


def basin_study_6d(
    base: Scenario,
    samples: int = 100_000,
    jacobians: tuple = STUDY_JACOBIANS,
    seed: int = 0,
    workers: int | None = None,
    executor=None,
    batch: int = DEFAULT_BATCH,
    progress=None,
    examples: int = 5,
) -> dict:
    """The 6-D basin study: for each Jacobian choice and image (unbounded, finite sensor), the
    first ``samples`` feasible starts of one stream of X_err uniform in ``STUDY_BOX`` (seeded), run
    to their outcome; plain data.

    Returns:
        ``box``, ``samples``, ``seed``; per Jacobian and image (``unbounded``/``sensor``):
        ``drawn`` (starts drawn to find ``samples`` feasible ones), ``feasible_fraction`` of the
        box with its interval, ``fraction`` (``converged``, ``interval_95``, ``feasible``),
        ``counts`` (every status), ``by_translation`` and ``by_rotation`` (fraction converged per
        size bin of the initial error), ``trajectory_steps``, ``elapsed_s``; and
        ``stereo_vs_mono_desired`` per image: over the starts feasible and run for both, how many
        converge with one only, with ``examples`` of each (their coordinates, the other's status
        and the sample's scenario as YAML text, ``yaml_dump_typed``, to re-run).
    """
    workers = default_workers() if workers is None else workers
    with study_executor(workers, executor) as runner:
        return _basin_study_6d(
            base, samples, jacobians, seed, workers, runner, batch, progress, examples
        )


def _basin_study_6d(base, samples, jacobians, seed, workers, executor, batch, progress, examples):
    rng = np.random.default_rng(seed)
    box = np.array(list(STUDY_BOX.values()))
    stream = np.zeros((0, 6))
    images = {False: "unbounded", True: "sensor"}
    needed = {(k, sensor): samples for k in jacobians for sensor in images}
    chosen = {}
    feasible_masks = {}
    templates = {key: group_scenario(base, SweepSpec(), *key) for key in needed}
    # Draw until every group has `samples` feasible starts (a finite sensor rejects most).
    while True:
        block = rng.uniform(-box, box, (max(samples, 1000), 6))
        errors = np.array([error_from_point(p).GetAsMatrix4() for p in block])
        stream = np.concatenate([stream, block])
        for key, template in templates.items():
            ok = start_statuses(template, errors) == 0
            feasible_masks[key] = np.concatenate([feasible_masks.get(key, np.zeros(0, bool)), ok])
        if all(np.count_nonzero(m) >= samples for m in feasible_masks.values()):
            break
    out = {
        "box": dict(STUDY_BOX),
        "box_units": {"tx": "m", "ty": "m", "tz": "m", "roll": "deg", "pitch": "deg", "yaw": "deg"},
        "samples": samples,
        "seed": seed,
        "translation_bins_m": list(TRANSLATION_BINS),
        "rotation_bins_deg": list(ROTATION_BINS),
        "groups": {},
        "stereo_vs_mono_desired": {},
    }
    outcomes = {}
    for key, mask in feasible_masks.items():
        kind, sensor = key
        index = np.flatnonzero(mask)[:samples]
        drawn = int(index[-1]) + 1 if len(index) else len(stream)
        chosen[key] = index
        if progress:
            progress(f"6-D basin study: {kind}, {images[sensor]} ({samples} feasible starts)")
        spec = SweepSpec(
            slice="random", samples=samples, seed=seed, jacobians=(kind,), sensors=(sensor,)
        )
        result = run_sweep(
            base, spec, workers=workers, executor=executor, batch=batch, points=stream[index]
        )
        codes = result.groups[key]["status"]
        outcomes[key] = dict(zip(index.tolist(), codes.tolist(), strict=True))
        converged = codes == Status.CONVERGED
        translation, angle = _sizes(stream[index])
        n_feasible = int(np.count_nonzero(mask[:drawn]))
        out["groups"].setdefault(kind, {})[images[sensor]] = {
            "drawn": drawn,
            "feasible_fraction": n_feasible / drawn,
            "feasible_fraction_interval_95": wilson_interval(n_feasible, drawn),
            "fraction": result.fractions()[kind][images[sensor]],
            "counts": result.counts()[kind][images[sensor]],
            "by_translation": _binned(translation, TRANSLATION_BINS, converged),
            "by_rotation": _binned(angle, ROTATION_BINS, converged),
            "trajectory_steps": result.trajectory_steps,
            "elapsed_s": result.elapsed,
        }
    if "stereo" in jacobians and "mono_desired" in jacobians:
        converged = int(Status.CONVERGED)
        for sensor, image in images.items():
            a, b = outcomes[("stereo", sensor)], outcomes[("mono_desired", sensor)]
            both = sorted(set(a) & set(b))
            only = {
                "stereo_only": [i for i in both if a[i] == converged != b[i]],
                "mono_desired_only": [i for i in both if b[i] == converged != a[i]],
            }
            entry = {"compared": len(both), **{k: len(v) for k, v in only.items()}}
            for name, indices in only.items():
                other, statuses = ("mono_desired", b) if name == "stereo_only" else ("stereo", a)
                kind = "stereo" if name == "stereo_only" else "mono_desired"
                entry[f"{name}_examples"] = [
                    {
                        "point": stream[i].tolist(),
                        other: Status(statuses[i]).label,
                        "scenario_yaml": yaml_dump_typed(
                            dataclasses.replace(
                                templates[(other, sensor)].with_initial_error(
                                    error_from_point(stream[i])
                                ),
                                name=f"{base.name}-6d-{image}-{name.replace('_', '-')}-{j}",
                            )
                        ),
                        "converges_with": kind,
                    }
                    for j, i in enumerate(indices[:examples])
                ]
            out["stereo_vs_mono_desired"][image] = entry
    return out


def save_basin_study(study: dict, out_dir: Path, name: str = "basins_6d") -> list:
    """Writes ``NAME.json`` (the study without the YAML texts) and each disagreement's scenario
    as ``NAME_examples/<scenario name>.scenario.yaml`` (with the Jacobian that does not converge;
    ``drake-ibvs simulate FILE`` re-runs it, ``--jacobian`` the other); returns the paths."""
    out_dir = Path(out_dir)
    folder = out_dir / f"{name}_examples"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    data = json.loads(json.dumps(study))
    for entry in data["stereo_vs_mono_desired"].values():
        for key in ("stereo_only_examples", "mono_desired_only_examples"):
            for example in entry.get(key, []):
                text = example.pop("scenario_yaml")
                scenario_name = parse_scenario(text).name
                path = folder / f"{scenario_name}.scenario.yaml"
                path.write_text(text)
                example["scenario_file"] = f"{folder.name}/{path.name}"
                paths.append(path)
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return [json_path, *paths]
