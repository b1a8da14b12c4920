"""Writing results: run records, figures, the Meshcat replay, rendered frames, and the reproduction
and stability reports: findings objects and their text, rendered from the numbers alone (the
experiments that produce them are ``drake_ibvs.studies``')."""
