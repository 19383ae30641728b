"""Evaluation of trained policies per fault mode: rollout recording, metrics, plots, videos.

- :mod:`faultloco.eval.rollout`: even split of the envs over fault modes, the recorded evaluation rollout;
- :mod:`faultloco.eval.metrics`: per-env and per-mode metrics from a recorded rollout (pure numpy);
- :mod:`faultloco.eval.plots`: violin plots of total reward per mode (paper Fig. 4 / Fig. 5);
- :mod:`faultloco.eval.video`: offscreen MuJoCo rendering of recorded robots.
"""

from .metrics import detection_delays, per_env_metrics, summarize_modes

__all__ = ["detection_delays", "per_env_metrics", "summarize_modes"]
