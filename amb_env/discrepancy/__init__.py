"""Model-measurement discrepancy workflow: locate, name, add, show (issue 6).

Modules: :mod:`.frf` (closed-loop responses with uncertainty), :mod:`.fastfrf` (per-bin
closed-loop model responses), :mod:`.locate` (z-scores, FDR bands, normalised chi^2),
:mod:`.fit` (effect fits, BIC selection), :mod:`.report` (JSON/Markdown/plots),
:mod:`.workflow` (end to end, augmented model files), :mod:`.study` (blind study),
:mod:`.synth` (synthetic records for tests).

``load_augmented(path)`` returns the :class:`~amb_env.model.rigs.RigParams` of a saved
augmented model (used by ``gym.make(..., model=FILE)``).
"""

from typing import Any

_WORKFLOW = ("ModelFileError", "load_augmented", "run_workflow", "save_augmented")


def __getattr__(name: str) -> Any:
    """Re-exports loaded on first use, so ``discrepancy.report``'s checks import light."""
    if name == "ExcitationError":
        from amb_env.discrepancy.frf import ExcitationError

        return ExcitationError
    if name in _WORKFLOW:
        from amb_env.discrepancy import workflow

        return getattr(workflow, name)
    raise AttributeError(f"module 'amb_env.discrepancy' has no attribute {name!r}")


__all__ = ["ExcitationError", "ModelFileError", "load_augmented", "run_workflow", "save_augmented"]
