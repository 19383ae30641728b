"""Foot gait bookkeeping at policy rate: air and contact times, last phase durations, swing peak height."""

from __future__ import annotations

import torch

from faultloco.envs.saved_state import load_tensor_state, tensor_state


class FootTimers:
    """Tracks per-foot phase timers of N envs; everything in place, no host sync."""

    def __init__(self, num_envs: int, num_feet: int, device: torch.device) -> None:
        shape = (num_envs, num_feet)
        self.air_time = torch.zeros(shape, device=device)
        self.contact_time = torch.zeros(shape, device=device)
        self.last_air_time = torch.zeros(shape, device=device)
        self.last_contact_time = torch.zeros(shape, device=device)
        self.swing_peak_z = torch.zeros(shape, device=device)
        self.in_contact = torch.zeros(shape, dtype=torch.bool, device=device)

    def update(self, contact: torch.Tensor, foot_z: torch.Tensor, dt: float) -> None:
        """Advance by one policy step given this step's contact flags [N,4] and foot heights [N,4]."""
        touchdown = contact & ~self.in_contact
        liftoff = ~contact & self.in_contact
        self.last_air_time.copy_(torch.where(touchdown, self.air_time, self.last_air_time))
        self.last_contact_time.copy_(torch.where(liftoff, self.contact_time, self.last_contact_time))
        self.air_time.copy_(torch.where(contact, torch.zeros_like(self.air_time), self.air_time + dt))
        self.contact_time.copy_(torch.where(contact, self.contact_time + dt, torch.zeros_like(self.contact_time)))
        # Swing peak: the running max of foot z while airborne, the current z in stance.
        self.swing_peak_z.copy_(torch.where(contact, foot_z, torch.maximum(self.swing_peak_z, foot_z)))
        self.in_contact.copy_(contact)

    def reset(self, mask: torch.Tensor, foot_z: torch.Tensor) -> None:
        m = mask.unsqueeze(-1)
        for t in (self.air_time, self.contact_time, self.last_air_time, self.last_contact_time):
            t.masked_fill_(m, 0.0)
        self.swing_peak_z.copy_(torch.where(m, foot_z, self.swing_peak_z))
        self.in_contact.masked_fill_(m, False)

    _STATE = ("air_time", "contact_time", "last_air_time", "last_contact_time", "swing_peak_z", "in_contact")

    def get_state(self) -> dict[str, torch.Tensor]:
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        load_tensor_state(self, self._STATE, state)
