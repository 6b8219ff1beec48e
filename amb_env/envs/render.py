"""Rendering of the pump environments: recent displacements, features and diagnosis."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_env.channels import ALL_STATES, AXES, FAULT_STATES
from amb_env.envs.config import EnvConfig
from amb_env.envs.costs import DIAGNOSES

if TYPE_CHECKING:  # matplotlib is imported on the first rgb frame only
    from matplotlib.figure import Figure

HISTORY = 60


class Renderer:
    """Keeps a short history and draws it with matplotlib (Agg) or as one text line."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.feats: deque = deque(maxlen=HISTORY)
        self.diag: deque = deque(maxlen=HISTORY)
        self.truth: deque = deque(maxlen=HISTORY)
        self.x_last: np.ndarray | None = None
        self.info: dict[str, Any] = {}
        self._fig: Figure | None = None

    def record(self, out: dict, obs: Any, diagnosis: int, info: dict) -> None:
        self.x_last = np.array(out["x"][0])
        mm = obs["multi_model"] if isinstance(obs, dict) and "multi_model" in obs else None
        self.feats.append(None if mm is None else np.array(mm))
        self.diag.append(diagnosis)
        self.truth.append(info["state_index"])
        self.info = info

    def render(self, mode: str):
        if mode == "ansi":
            return self._ansi()
        return self._rgb()

    def _ansi(self) -> str:
        if not self.diag:
            return "no step yet"
        i = self.info
        return (f"t={i['time_s']:.2f}s block={i['block']} speed={i['speed_rpm']:.0f}rpm "
                f"true={ALL_STATES[self.truth[-1]]} (s={i['severity']:.2f}) "
                f"diagnosis={DIAGNOSES[self.diag[-1]]}")

    def _rgb(self) -> np.ndarray:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        if self._fig is None:
            self._fig = plt.figure(figsize=(8, 6), dpi=80)
        fig = self._fig
        fig.clf()
        ax1, ax2, ax3 = fig.subplots(3, 1)
        if self.x_last is not None:
            t = np.arange(self.x_last.shape[0]) / 10.0  # ms
            for a, name in enumerate(AXES):
                ax1.plot(t, self.x_last[:, a] * 1e6, label=name, lw=0.8)
            ax1.legend(loc="upper right", fontsize=7, ncol=4)
        ax1.set(xlabel="t in block [ms]", ylabel="x [um]")
        feats = [f for f in self.feats if f is not None]
        if feats:
            F = np.array(feats)
            for k, name in enumerate(FAULT_STATES[: F.shape[1]]):
                ax2.plot(F[:, k], label=f"model {name}")
            ax2.legend(loc="upper left", fontsize=7, ncol=4)
        ax2.set(ylabel="log residual std")
        ax3.step(range(len(self.truth)), list(self.truth), where="post", label="true", lw=2)
        ax3.step(range(len(self.diag)), list(self.diag), where="post", label="diagnosis", ls="--")
        ax3.set(yticks=range(4), yticklabels=FAULT_STATES, xlabel="block")
        ax3.legend(loc="upper left", fontsize=7)
        fig.tight_layout()
        canvas = fig.canvas
        if not isinstance(canvas, FigureCanvasAgg):
            raise RuntimeError(f"rgb_array rendering needs an Agg canvas, got {type(canvas).__name__}")
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
