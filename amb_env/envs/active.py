"""Active diagnosis: the agent also chooses the next block's test-signal tones.

``amb_env/AMBPumpActive-v0`` has the observation and rewards of ``AMBPump-v0`` and the
action ``MultiDiscrete([4, len(TONE_SETS)])``: the diagnosis of the observed block and
the index of the tone pair that excites the next block. Each tone pair is two sines on
the block's DFT grid (20 Hz), on all four axes with fixed, axis-specific phases, each at
half the configured test amplitude. Transfer factors are then reported at the chosen
tones, and the multi-model bank predicts the response to the chosen signal. Changing
the tones restarts the synchronous average and excites a transient, so switching has a
price; a policy can learn which excitation reveals a fault soonest.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from amb_env.channels import FAULT_STATES
from amb_env.envs.ambpump import AMBPumpEnv
from amb_env.envs.core import BLOCK, FS

#: Tone pairs [Hz] on the 20 Hz grid, spanning the rotor modes of both rigs.
TONE_SETS: tuple[tuple[float, float], ...] = (
    (60.0, 200.0), (100.0, 300.0), (140.0, 280.0), (200.0, 460.0),
    (280.0, 640.0), (300.0, 760.0), (460.0, 1000.0), (640.0, 980.0),
)


def tone_block(tones: tuple[float, float], amplitude_a: float, seed: int) -> np.ndarray:
    """One period (500 samples, 4 axes) of the two-tone test signal [A]."""
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, (2, 4))
    t = np.arange(BLOCK) / FS
    return sum(0.5 * amplitude_a * np.cos(2 * np.pi * f * t[:, None] + phases[k]) for k, f in enumerate(tones))


class AMBPumpActiveEnv(AMBPumpEnv):
    """:class:`AMBPumpEnv` whose action also picks the next block's tones (module docstring).

    ## Version History

    * v0: initial version (8 tone pairs).
    """

    def __init__(self, render_mode: str | None = None, **kwargs) -> None:
        super().__init__(render_mode=render_mode, **kwargs)
        amp = self.cfg.test_amplitude_a
        self._blocks_by_set = [tone_block(t, amp, seed=self.cfg.test_seed + k) for k, t in enumerate(TONE_SETS)]
        self._tone_set = -1
        self._set_tones(0)
        self._dict_space = spaces.Dict({**self._dict_space.spaces,
                                        "tone_set": spaces.Box(0.0, 1.0, (len(TONE_SETS),), np.float32)})
        self.observation_space = spaces.flatten_space(self._dict_space) if self.cfg.flatten else self._dict_space

    def _make_action_space(self) -> spaces.Space:
        return spaces.MultiDiscrete([len(FAULT_STATES), len(TONE_SETS)])

    def _set_tones(self, k: int) -> None:
        if k == self._tone_set:
            return
        self._tone_set = k
        self._batch.set_test_block(self._blocks_by_set[k])
        self._features.set_test_block(self._blocks_by_set[k], TONE_SETS[k])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._set_tones(0)
        return super().reset(seed=seed, options=options)

    def _diagnosis(self, action: int | np.ndarray) -> int:
        return int(np.asarray(action)[0])

    def _apply_action(self, action: int | np.ndarray) -> None:
        self._set_tones(int(np.asarray(action)[1]))

    def _observe(self, out):
        obs, info = super()._observe(out)
        onehot = np.zeros(len(TONE_SETS), np.float32)
        onehot[self._tone_set] = 1.0
        if self.cfg.flatten:
            obs = np.concatenate([obs, onehot]).astype(np.float32)
        else:
            obs["tone_set"] = onehot
        info["tones_hz"] = TONE_SETS[self._tone_set]
        return obs, info
