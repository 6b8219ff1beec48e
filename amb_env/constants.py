"""Constants shared by every part of the package, defined once.

``FS_HZ`` and ``BLOCK`` are the rigs' controller sample rate and the environment's block
(one period of the test signal). ``CACHE_VERSIONS`` is the single table of on-disk cache
schemas: bump an entry when the content of that cache changes for the same key (see
:func:`amb_env._io.cache_key`).
"""

from __future__ import annotations

#: Controller and recording sample rate of both rigs [Hz].
FS_HZ: float = 10_000.0
#: Samples per environment step (50 ms), one period of the 20 Hz-grid test signal.
BLOCK: int = 500
#: On-disk cache schema per kind: ``model`` (reduced closed loops), ``opsens`` (their
#: first-order operating-point derivatives), ``extractor``
#: (fitted feature pipelines), ``episodes`` (benchmark episode records).
CACHE_VERSIONS: dict[str, int] = {"model": 5, "extractor": 12, "episodes": 5, "opsens": 4}
