"""results/scripts/probe_contacts.py: per-foot contact counts and the spread of one foot's contacts."""

import importlib.util
import sys
from pathlib import Path

import torch

SCRIPTS = Path(__file__).parents[1] / "results" / "scripts"
sys.path.insert(0, str(SCRIPTS))  # the probe imports probe_common from its own folder
spec = importlib.util.spec_from_file_location("probe_contacts", SCRIPTS / "probe_contacts.py")
probe_contacts = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe_contacts)


def test_foot_spread_counts_each_foot_and_its_largest_offset_from_the_mean():
    pos = torch.tensor([[0.0, 0.0, 0.0], [0.002, 0.0, 0.0],  # foot 7: two contacts 2 mm apart
                        [1.0, 1.0, 0.0],                      # foot 3: one contact
                        [5.0, 0.0, 0.0], [5.0, 0.003, 0.0], [5.0, 0.006, 0.0]], dtype=torch.double)  # foot 9: three
    key = torch.tensor([7, 7, 3, 9, 9, 9])
    counts, spread = probe_contacts.foot_spread(pos, key)  # keys in sorted order: 3, 7, 9
    assert counts.tolist() == [1, 2, 3]
    assert torch.allclose(spread, torch.tensor([0.0, 0.001, 0.003], dtype=torch.double))


def test_collider_groups_names_every_robot_collider(rough_env):
    groups = probe_contacts.collider_groups(rough_env.sim.mjm)
    found = sorted(groups.values())
    assert found.count("foot") == 4 and found.count("hip") == 4 and found.count("thigh") == 4
    assert found.count("calf") == 8 and found.count("body") == 3  # two spheres per calf; trunk and two head spheres
    assert len(groups) == 23
