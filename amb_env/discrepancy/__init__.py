"""Model-measurement discrepancy workflow: locate, name, add, show (issue 6).

Modules: :mod:`.frf` (closed-loop responses with uncertainty), :mod:`.fastfrf` (per-bin
closed-loop model responses), :mod:`.locate` (z-scores, FDR bands, normalised chi^2),
:mod:`.fit` (effect fits, BIC selection), :mod:`.report` (JSON/Markdown/plots),
:mod:`.workflow` (end to end, augmented model files), :mod:`.study` (blind study),
:mod:`.synth` (synthetic records for tests).

``load_augmented(path)`` returns the :class:`~amb_env.model.rigs.RigParams` of a saved
augmented model (used by ``gym.make(..., model=FILE)``).
"""

from amb_env.discrepancy.frf import ExcitationError
from amb_env.discrepancy.workflow import ModelFileError, load_augmented, run_workflow, save_augmented

__all__ = ["ExcitationError", "ModelFileError", "load_augmented", "run_workflow", "save_augmented"]
