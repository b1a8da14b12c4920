"""The error of an invalid scenario value, in a module of its own: the command line names it
(exit 2) without importing the simulation stack (``drake-ibvs --help`` and ``--version`` import
neither Drake nor scipy). Only the standard library is imported."""


class ScenarioError(ValueError):
    """An invalid scenario value. ``field`` is the dotted name of the offending key."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
