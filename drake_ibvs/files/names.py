"""The names in an output folder: the tool's own (its lock, its manifest, its temporary folder),
the names drake-ibvs writes (``FILE_NAMES``), the order they are renamed into place (completion
markers last), and the refusal of a folder or file (``FolderError``).

Only the standard library is used.
"""

import re

LOCK_FILE = ".drake-ibvs.lock"
MANIFEST_FILE = ".drake-ibvs.json"
STAGING_PREFIX = ".drake-ibvs.staging-"
MARKER = "drake-ibvs"  # the manifest's "written_by"
MANIFEST_FORMAT = 1
MAX_MANIFEST_BYTES = 1 << 20
MAX_DEPTH = 4  # subfolders of subfolders: the deepest drake-ibvs writes is 1
# Renamed last, removed first: their presence marks a complete result.
COMPLETION_MARKERS = (
    "linearization.json",
    "certificate.json",
    "sweep.json",
    "reproduce.json",
    "analysis.json",
    "summary.json",
)

# The names drake-ibvs writes in an output folder (each pattern matches a whole name).
_NAME = r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}"  # a scenario's name (scenarios.validate)
_FIGURE = r"\.(?:png|svg|pdf)"
_RUN_FIGURES = "run|feature_errors|error_norm|twist|pose|jacobian_condition|camera_path|joints"
_ANALYSIS_FIGURES = (
    "poles_and_gains|max_stable_gain_vs_latency|condition_[a-z0-9_]+|spectral_radius_along_case2"
    "|points_noise"
)
FILE_NAMES = {
    "a run's files": rf"scenario\.yaml|trajectory\.csv|summary\.json|(?:{_RUN_FIGURES}){_FIGURE}",
    "a comparison's figures": rf"{_NAME}_(?:errors|image_trajectories|error_norms){_FIGURE}",
    "a linearisation": r"linearization\.json",
    "a certificate": rf"certificate\.json|certificate_[a-z0-9_]+{_FIGURE}",
    "a sweep's files": r"(?:sweep|sweep_[a-z0-9_]+|interrupted_sweep)\.(?:csv|npz|json|png|svg|pdf)",
    "the reports": r"report\.md|reproduce\.json|analysis\.json|basins_6d(?:_noisy)?\.json",
    "the analysis's figures": rf"(?:{_ANALYSIS_FIGURES}){_FIGURE}",
    "an example scenario": rf"{_NAME}\.scenario\.yaml",
    "a rendered frame": r"frame_[0-9]{4,}_[a-z]+\.png",
    "a Meshcat replay": rf"{_NAME}\.html",
}
_KNOWN_FILE = re.compile("|".join(f"(?:{pattern})" for pattern in FILE_NAMES.values()))
_KNOWN_FOLDER = re.compile(_NAME)  # a run of a comparison, basins_6d_examples, frames
_STAGING = re.compile(re.escape(STAGING_PREFIX) + r"[0-9a-f]{8,32}")


def is_known_file_name(name: str) -> bool:
    """Whether ``name`` is one drake-ibvs writes in an output folder (``FILE_NAMES``)."""
    return isinstance(name, str) and _KNOWN_FILE.fullmatch(name) is not None


def is_known_folder_name(name: str) -> bool:
    """Whether ``name`` is one drake-ibvs gives a subfolder of an output folder."""
    return isinstance(name, str) and _KNOWN_FOLDER.fullmatch(name) is not None


class FolderError(ValueError):
    """An output folder (or file) the command refuses; ``field`` is the option (``--out``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def _commit_order(names) -> list:
    """Completion markers last (in ``COMPLETION_MARKERS`` order), the others by name."""
    return sorted(
        names,
        key=lambda n: (
            n in COMPLETION_MARKERS,
            COMPLETION_MARKERS.index(n) if n in COMPLETION_MARKERS else 0,
            n,
        ),
    )
