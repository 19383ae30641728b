"""Foot gait bookkeeping: air and contact times and last phase durations (kept by the simulation at every physics
step), swing peak height (per policy step)."""

from __future__ import annotations

import torch

from faultloco.envs.inplace import masked_assign
from faultloco.envs.saved_state import load_tensor_state, tensor_state


class FootTimers:
    """Per-foot phase timers of N envs; everything in place, no host sync.

    The air and contact times are the simulation's ``contact_timers``: its contact kernel advances them at every
    physics step from the foot's net contact force, as IsaacLab's ContactSensor with ``track_air_time`` does, so
    they resolve 5 ms, not the 20 ms policy step. This class keeps the swing peak (per policy step), and resets
    and saves all of them.
    """

    def __init__(self, timers: dict[str, torch.Tensor]) -> None:
        self.air_time = timers["air_time"]
        self.contact_time = timers["contact_time"]
        self.last_air_time = timers["last_air_time"]
        self.last_contact_time = timers["last_contact_time"]
        self.swing_peak_z = torch.zeros_like(self.air_time)

    def update(self, contact: torch.Tensor, foot_z: torch.Tensor) -> None:
        """Advance the swing peak by one policy step: the running max of foot z while airborne (``contact``
        [N,4] false), the current z in stance."""
        torch.where(contact, foot_z, torch.maximum(self.swing_peak_z, foot_z), out=self.swing_peak_z)

    def reset(self, mask: torch.Tensor, foot_z: torch.Tensor) -> None:
        m = mask.unsqueeze(-1)
        for t in (self.air_time, self.contact_time, self.last_air_time, self.last_contact_time):
            t.masked_fill_(m, 0.0)
        masked_assign(self.swing_peak_z, m, foot_z)

    _STATE = ("air_time", "contact_time", "last_air_time", "last_contact_time", "swing_peak_z")

    def get_state(self) -> dict[str, torch.Tensor]:
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        load_tensor_state(self, self._STATE, state)
