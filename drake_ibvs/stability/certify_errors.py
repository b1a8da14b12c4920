"""``CertificationError``, the failure of ``certify``'s own machinery: here, below every module
that raises it (``certify_lyapunov`` re-exports it, its first home)."""


class CertificationError(RuntimeError):
    """The proof's own machinery failed (not the loop, not the user's input): the chart's
    linearisation disagrees with ``linearize``'s, the Lyapunov matrix is too ill-conditioned to
    invert with a proof, the linearisation is not finite, or the latency states' completed
    square is not proved (``certify_latency``). ``certify``'s command writes it as the status
    ``solver_failed``."""


__all__ = ["CertificationError"]
