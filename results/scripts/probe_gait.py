"""The gait of a trained run, per fault mode and foot, for checking that an env change leaves it alone (issue 6:
"physics settings may be tuned only with evidence that the gait and the task are unchanged"):

    python results/scripts/probe_gait.py --run RUN [--num-envs 256] [--steps 300] [--out gait.json] \
        [task.sim.terrain_contacts=spheres ...]
    python results/scripts/probe_gait.py --compare A.json B.json [--out diff.json]   # the largest changes
    python results/scripts/probe_gait.py --table A.json B.json ... --mode LF [--terms T ...] [--out t.md]

Under the run's policy (label routing and true velocity for a MoE, so the policy and not its estimators is
compared) it counts, after each policy step and leaving out the first ``--skip`` steps after each reset, per
mode and foot: the duty factor (the share of steps the foot is in contact, by the env's own contact flag: net
force above ``sim.contact_force_threshold``), the touchdowns per second, the mean swing and stance times (the
env's air and contact timers, read at each touchdown and lift-off) and the mean swing peak above the stance
height; and per mode the mean of each reward term per step (the env's weighted ``step_terms``). Run it twice
with the same seed, once with the change as a task override, and compare the two JSON files with ``--compare``:
per quantity the largest change over modes and feet (the failed legs' rare swings are left out of the swing and
stance times where a foot touches down less than once a second, as a handful of events says little).
``--table`` lines up many results (runs, checkpoints) in one mode: per run the duty factor and touchdowns per
second of each foot and the chosen reward terms per step, as a markdown table (each row labelled by its file's
name).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from faultloco.envs.faults import LEGS as FEET  # the env's foot order
from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result

def _mode_index(modes: list[str]) -> tuple[list[str], torch.Tensor]:
    names = sorted(set(modes), key=modes.index)
    return names, torch.tensor([names.index(m) for m in modes])


GAIT = ("duty_factor", "touchdowns_per_s", "swing_time_s", "stance_time_s", "swing_peak_m")
RARE_TOUCHDOWNS_PER_S = 1.0


def compare_gaits(a: dict, b: dict) -> dict:
    """{quantity: the largest |B - A| over modes and feet (reward terms: over modes and terms), where, A, B}."""
    if set(a["modes"]) != set(b["modes"]):
        raise SystemExit(f"probe_gait.py: modes differ: {sorted(a['modes'])} against {sorted(b['modes'])}")
    out = {}
    for key in (*GAIT, "reward_terms_per_step"):
        best = None
        for mode, ra in a["modes"].items():
            rb = b["modes"][mode]
            for name, va in ra[key].items():
                rare = key in ("swing_time_s", "stance_time_s") and min(
                    ra["touchdowns_per_s"][name], rb["touchdowns_per_s"][name]) < RARE_TOUCHDOWNS_PER_S
                if rare:
                    continue
                d = abs(rb[key][name] - va)
                if best is None or d > best["abs_diff"]:
                    best = {"abs_diff": d, "mode": mode, "which": name, "a": va, "b": rb[key][name]}
        out[key] = best
    totals = {m: (sum(a["modes"][m]["reward_terms_per_step"].values()), sum(b["modes"][m]["reward_terms_per_step"].values()))
              for m in a["modes"]}
    out["reward_per_step"] = {m: {"a": ta, "b": tb} for m, (ta, tb) in totals.items()}
    return out


def main_compare(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description="the largest gait changes between two probe_gait.py results")
    p.add_argument("--compare", nargs=2, type=Path, required=True, metavar=("A", "B"))
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    a, b = (json.loads(path.read_text()) for path in args.compare)
    result = {"a": str(args.compare[0]), "b": str(args.compare[1]), "largest": compare_gaits(a, b)}
    for key, r in result["largest"].items():
        if key != "reward_per_step":
            print(f"{key:22s} {r['abs_diff']:.4f}  ({r['mode']}, {r['which']}: {r['a']:.4f} -> {r['b']:.4f})")
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


def gait_table(results: list[tuple[str, dict]], mode: str, terms: list[str]) -> str:
    """Markdown: one row per (label, probe result) in ``mode``: duty factor and touchdowns/s per foot, ``terms``."""
    head = ["run", *(f"duty {f}" for f in FEET), *(f"touchdowns/s {f}" for f in FEET), *terms]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for label, result in results:
        if mode not in result["modes"]:
            raise SystemExit(f"probe_gait.py: {label} has no mode {mode!r} (it has {sorted(result['modes'])})")
        r = result["modes"][mode]
        missing = [t for t in terms if t not in r["reward_terms_per_step"]]
        if missing:
            raise SystemExit(f"probe_gait.py: {label} has no reward term {missing[0]!r}")
        cells = [f"{r['duty_factor'][f]:.3f}" for f in FEET] + [f"{r['touchdowns_per_s'][f]:.2f}" for f in FEET]
        cells += [f"{r['reward_terms_per_step'][t]:.4f}" for t in terms]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines) + "\n"


def main_table(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description="probe_gait.py results side by side in one fault mode")
    p.add_argument("--table", nargs="+", type=Path, required=True, metavar="RESULT")
    p.add_argument("--mode", required=True, help="fault mode, e.g. LF")
    p.add_argument("--terms", nargs="*", default=["track_lin_vel_xy_exp", "track_height_exp"],
                   help="reward terms (per step, weighted) to add as columns")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    table = gait_table([(path.stem, json.loads(path.read_text())) for path in args.table], args.mode, args.terms)
    print(table, end="")
    if args.out:
        args.out.write_text(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--compare" in argv:
        return main_compare(argv)
    if "--table" in argv:
        return main_table(argv)
    args = parse_probe_args(__doc__, argv, num_envs=256, steps=300)
    env, modes = probe_env(args)
    policy = probe_policy(env, args, oracle_inputs=True)
    names, mode_of = _mode_index(modes)
    one_hot = (mode_of.to(env.device)[:, None] == torch.arange(len(names), device=env.device)).float()  # [N, M]
    s, feet = env.state, env.feet
    sums = {}  # per mode (rows): sums over the counted env-steps

    def add(name: str, x: torch.Tensor) -> None:
        sums[name] = sums.get(name, 0) + one_hot.T @ x

    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    prev = s.foot_contact.clone()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            swing_peak = feet.swing_peak_z.clone()  # the swing's peak before this step's touchdown resets it
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            keep = (since_reset > args.skip).float()[:, None]
            contact = s.foot_contact
            down, up = (contact & ~prev).float() * keep, (~contact & prev).float() * keep
            add("counted", keep)
            add("contact_steps", contact.float() * keep)
            add("touchdowns", down)
            add("swing", feet.last_air_time * down)
            add("peak", (swing_peak - s.foot_swing_peak_z) * down)  # in stance the peak is the foot's height
            add("liftoffs", up)
            add("stance", feet.last_contact_time * up)
            add("terms", env.rewards.step_terms * keep)
            prev = contact.clone()
    counted = sums["counted"][:, 0]
    if float(counted.min()) == 0:
        raise SystemExit("probe_gait.py: a mode was never counted; lower --skip or raise --steps")
    touchdowns, liftoffs = sums["touchdowns"], sums["liftoffs"]
    contact_steps, swing_sum, peak_sum = sums["contact_steps"], sums["swing"], sums["peak"]
    stance_sum, term_sum = sums["stance"], sums["terms"]
    seconds = counted[:, None] * env.step_dt
    per_mode = {}
    for m, name in enumerate(names):
        per_mode[name] = {
            "env_steps": float(counted[m]),
            "duty_factor": dict(zip(FEET, (contact_steps[m] / counted[m]).tolist())),
            "touchdowns_per_s": dict(zip(FEET, (touchdowns[m] / seconds[m]).tolist())),
            "swing_time_s": dict(zip(FEET, (swing_sum[m] / touchdowns[m].clamp(min=1)).tolist())),
            "stance_time_s": dict(zip(FEET, (stance_sum[m] / liftoffs[m].clamp(min=1)).tolist())),
            "swing_peak_m": dict(zip(FEET, (peak_sum[m] / touchdowns[m].clamp(min=1)).tolist())),
            "reward_terms_per_step": dict(zip(env.rewards.names, (term_sum[m] / counted[m]).tolist())),
        }
    result = {"run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
              "seed": args.seed, "overrides": args.task_overrides, "modes": per_mode}
    for name, r in per_mode.items():
        row = lambda key: " ".join(f"{v:.3f}" for v in r[key].values())  # noqa: E731
        print(f"{name:8s} duty {row('duty_factor')} | touchdowns/s {row('touchdowns_per_s')} | "
              f"swing s {row('swing_time_s')} | peak m {row('swing_peak_m')}")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
