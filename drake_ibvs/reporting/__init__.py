"""Writing results: run records, figures, the Meshcat replay, rendered frames, and the reproduction
and stability reports (each computes a findings object first, then renders it)."""
