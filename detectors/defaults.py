"""Default sample rate and block length of the detector functions, defined once for ``detectors``.

The detectors are generic (they work on any record), so every function takes ``fs`` and
the block length as arguments; these are only their defaults, the paper's rig values:
10 kHz and 500-sample blocks (50 ms, 20 Hz bins). ``detectors`` does not import
``amb_env``; ``tests/test_architecture.py`` checks that these equal
``amb_env.constants.FS_HZ`` and ``amb_env.constants.BLOCK``.
"""

from __future__ import annotations

#: Default sample rate of the detector functions [Hz].
FS_HZ: float = 10_000.0
#: Default block length [samples] (the Goertzel block and the test-signal period).
BLOCK: int = 500
