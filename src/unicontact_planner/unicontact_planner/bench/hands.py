"""`unicontact bench hands`: hands and grippers nobody here wrote, on the `bench meshes`
objects, beside the bundled hands in the same run (issue 20).

Descriptions (fetched at run time, never vendored; scenarios/third_party.py):
- robosuite 1.5.2 MJCF grippers and hands with meshes: Robotiq 2F-85, 2F-140 and 3-finger,
  Kinova Jaco 3-finger, Franka Panda, Rethink, UFactory xArm, Boston Dynamics (one moving
  jaw), Inspire and Fourier right hands. robosuite composes each gripper file into a
  robot model whose <compiler> says angle="radian"; a gripper file without a <compiler>
  of its own is used the same way: a copy with <compiler angle="radian" meshdir=its
  folder/> (`robosuite_gripper`), cached beside the unpacked assets. Nothing else is
  changed.
- pybullet 3.2.7's franka_panda/panda.urdf (arm + hand, OBJ meshes) with a floating base.
Contact frames are detected (robots/fingers.py); K = min(3, number of contact frames):
2 for parallel and one-jaw grippers, 3 for hands. Joint couplings (MJCF equalities and
tendons) are modelled by the loader (robots/couplings.py); a description whose couplings
contradict its joint ranges is refused (RobotModelError, reported as `load_error`; its
tasks end INVALID_INPUT). `--meshes` runs a subset of the objects.

Every task is one of `bench meshes` (5 Open3D meshes x 4 wrenches x N x 6 / N x 3 clouds),
through `batch.BatchRunner` (what `synthesize --batch` runs); every claimed success goes
through the independent checker (bench/checks.py: URDF via pinocchio, MJCF via MuJoCo's
compiler and mj_kinematics) against the mesh's signed distance. Figures per hand: SR
(verified), n, internal_errors, total_ms_p50 / p95, status counts, the most frequent
failure messages, and for third-party hands SR / (mean SR of the bundled hands). The
command exits 1 when any task ends INTERNAL_ERROR (an internal exception is a bug).

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from ..scenarios.hands import DEFAULT_HANDS

ROBOSUITE_GRIPPERS = {
    "robotiq_2f85": "robotiq_gripper_85.xml",
    "robotiq_2f140": "robotiq_gripper_140.xml",
    "robotiq_3f": "robotiq_gripper_s.xml",
    "jaco_3f": "jaco_three_finger_gripper.xml",
    "panda_mjcf": "panda_gripper.xml",
    "rethink": "rethink_gripper.xml",
    "xarm": "xarm7_gripper.xml",
    "bd_jaw": "bd_gripper.xml",
    "inspire_right": "inspire_right_hand.xml",
    "fourier_right": "fourier_right_hand.xml",
}
# Further robosuite descriptions the tests use (mirror images of the two hands above).
ROBOSUITE_EXTRA = {"inspire_left": "inspire_left_hand.xml",
                   "fourier_left": "fourier_left_hand.xml"}
PYBULLET_ROBOTS = {"franka_panda_urdf": "franka_panda/panda.urdf"}
THIRD_PARTY_HANDS = tuple(ROBOSUITE_GRIPPERS) + tuple(PYBULLET_ROBOTS)
TOP_MESSAGES = 3


def robosuite_gripper(file_name: str) -> Path:
    """A robosuite gripper MJCF as robosuite uses it: the file itself when it has a
    <compiler>, else a cached copy with <compiler angle="radian" meshdir=.../> added.
    Raises AssetUnavailable."""
    from ..scenarios.third_party import cache_root, robosuite_assets

    source = robosuite_assets() / "grippers" / file_name
    text = source.read_text()
    if re.search(r"<compiler\b", text):
        return source
    composed = cache_root() / "robosuite-composed" / file_name
    wrapped = re.sub(r"(<mujoco\b[^>]*>)",
                     rf'\1\n  <compiler angle="radian" meshdir="{source.parent}"/>',
                     text, count=1)
    if not composed.is_file() or composed.read_text() != wrapped:
        composed.parent.mkdir(parents=True, exist_ok=True)
        tmp = composed.with_suffix(".tmp")
        tmp.write_text(wrapped)
        tmp.replace(composed)
    return composed


def third_party_description(name: str) -> Path:
    """The description file of one of THIRD_PARTY_HANDS / ROBOSUITE_EXTRA (fetched)."""
    from ..scenarios.third_party import pybullet_data

    if name in ROBOSUITE_GRIPPERS or name in ROBOSUITE_EXTRA:
        return robosuite_gripper({**ROBOSUITE_GRIPPERS, **ROBOSUITE_EXTRA}[name])
    if name in PYBULLET_ROBOTS:
        return pybullet_data() / PYBULLET_ROBOTS[name]
    raise KeyError(f"unknown third-party hand '{name}'; known: "
                   f"{', '.join(THIRD_PARTY_HANDS + tuple(ROBOSUITE_EXTRA))}")


def contacts_for(robot) -> int:
    """K for a hand: 2 for a two-jaw gripper, 3 for hands with three or more fingers."""
    return min(3, len(robot.contact_frames))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--third-party", default=",".join(THIRD_PARTY_HANDS),
                        help="comma-separated third-party hands (default %(default)s)")
    parser.add_argument("--bundled", default=",".join(DEFAULT_HANDS),
                        help="comma-separated bundled hands run alongside "
                             "(default %(default)s)")
    parser.add_argument("--out-dir", default="bench_out/hands",
                        help="clouds, Markdown and JSON go here (default %(default)s)")
    parser.add_argument("--meshes", default="",
                        help="comma-separated subset of the bench meshes' objects to run "
                             "(default: all; 8 tasks per hand and mesh)")


def _percentile(values, q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if len(values) else float("nan")


def _summary(records: list[dict]) -> dict:
    import numpy as np

    status: dict[str, int] = {}
    messages: dict[str, int] = {}
    for r in records:
        status[r["status"]] = status.get(r["status"], 0) + 1
        if not r["verified"]:
            key = (r["message"] or "; ".join(r["failures"]) or r["status"])[:120]
            messages[key] = messages.get(key, 0) + 1
    top = sorted(messages.items(), key=lambda kv: -kv[1])[:TOP_MESSAGES]
    return {"SR": float(np.mean([r["verified"] for r in records])) if records else 0.0,
            "n": len(records),
            "internal_errors": sum(r["status"] == "INTERNAL_ERROR" for r in records),
            "false_successes": sum(r["claimed"] and not r["verified"] for r in records),
            "total_ms_p50": _percentile([r["total_ms"] for r in records], 50),
            "total_ms_p95": _percentile([r["total_ms"] for r in records], 95),
            "status": status,
            "top_failures": [{"count": c, "message": m} for m, c in top]}


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from unicontact_perception.errors import InvalidInput

    from ..batch import BatchRunner
    from ..robots import load_robot
    from ..scenarios.checks import check_result
    from .meshes import MESHES, make_tasks, mesh_signed_distance

    third = [h.strip() for h in args.third_party.split(",") if h.strip()]
    bundled = [h.strip() for h in args.bundled.split(",") if h.strip()]
    if not third and not bundled:
        raise InvalidInput("--third-party and --bundled list no robot")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seed = int(getattr(args, "seed", 0) or 0)

    descriptions, unavailable = {}, {}
    for name in third:
        try:
            descriptions[name] = str(third_party_description(name))
        except KeyError as exc:
            raise InvalidInput(str(exc)) from exc
        except Exception as exc:   # AssetUnavailable: reported, the rest still runs
            unavailable[name] = str(exc)
    descriptions.update({name: name for name in bundled})
    hands = [h for h in third + bundled if h in descriptions]
    contacts, load_errors = {}, {}
    for hand in hands:
        try:
            contacts[hand] = contacts_for(load_robot(descriptions[hand]))
        except Exception as exc:   # a description the loader refuses: its tasks fail too
            load_errors[hand] = f"{type(exc).__name__}: {exc}"
            contacts[hand] = 2
    tasks, meshes = make_tasks(out, hands, seed)
    chosen = [m.strip() for m in (getattr(args, "meshes", "") or "").split(",") if m.strip()]
    unknown = sorted(set(chosen) - set(MESHES))
    if unknown:
        raise InvalidInput(f"--meshes: unknown {unknown}; the bench meshes are {list(MESHES)}")
    if chosen:
        tasks = [t for t in tasks if t["id"].split("/")[0] in chosen]
        meshes = {name: mesh for name, mesh in meshes.items() if name in chosen}
    for task in tasks:
        hand = task["id"].split("/")[2]
        task["robot"], task["contacts"] = descriptions[hand], contacts[hand]
    sdfs = {name: mesh_signed_distance(mesh) for name, mesh in meshes.items()}
    runner = BatchRunner()
    records = []
    for task in tasks:
        result = runner.run_task(task)
        mesh_name, task_name, hand, columns = task["id"].split("/")
        failures = []
        if result["success"]:
            robot = load_robot(task["robot"])
            failures = check_result(result, robot.urdf_path, robot.floating_base,
                                    sdfs[mesh_name], num_contacts=task["contacts"]).failures
        records.append({"id": task["id"], "hand": hand, "columns": int(columns),
                        "status": result["status"], "claimed": bool(result["success"]),
                        "verified": bool(result["success"]) and not failures,
                        "failures": failures, "total_ms": result["timing_ms"]["total"],
                        "message": result.get("message", "")[:300]})
    per_hand = {hand: _summary([r for r in records if r["hand"] == hand]) for hand in hands}
    for hand in hands:
        per_hand[hand].update(contacts=contacts[hand], robot=descriptions[hand],
                              third_party=hand in third)
        if hand in load_errors:
            per_hand[hand]["load_error"] = load_errors[hand]
    bundled_sr = [per_hand[h]["SR"] for h in bundled if h in per_hand]
    bundled_mean = float(np.mean(bundled_sr)) if bundled_sr else float("nan")
    for hand in third:
        if hand in per_hand:
            per_hand[hand]["SR_vs_bundled"] = (per_hand[hand]["SR"] / bundled_mean
                                               if bundled_mean > 0 else float("nan"))
    internal = sum(h["internal_errors"] for h in per_hand.values())
    totals = [r["total_ms"] for r in records]

    lines = [f"# Hands on held-out meshes ({', '.join(meshes)}; seed {seed})", "",
             "| hand | K | n | SR | SR / bundled mean | internal errors | false succ. "
             "| total p50 [ms] | total p95 [ms] |", "|---|---|---|---|---|---|---|---|---|"]
    for hand, h in per_hand.items():
        rel = f"{h['SR_vs_bundled']:.2f}" if "SR_vs_bundled" in h else "(bundled)"
        lines.append(f"| {hand} | {h['contacts']} | {h['n']} | {h['SR']:.2f} | {rel} | "
                     f"{h['internal_errors']} | {h['false_successes']} | "
                     f"{h['total_ms_p50']:.1f} | {h['total_ms_p95']:.1f} |")
    lines += ["", f"bundled mean SR {bundled_mean:.3f}; INTERNAL_ERROR {internal}", ""]
    for hand, h in per_hand.items():
        lines.append(f"- {hand}: status {h['status']}")
        lines += [f"    - {m['count']} x {m['message']}" for m in h["top_failures"]]
    lines += [f"- {name}: unavailable ({why})" for name, why in unavailable.items()]
    lines += [f"- {name}: not loaded ({why[:300]})" for name, why in load_errors.items()]
    figures = {"seed": seed, "meshes": list(meshes), "hands": per_hand,
               "bundled_mean_SR": bundled_mean, "internal_errors": internal,
               "unavailable": unavailable,
               "p50_ms": _percentile(totals, 50), "p95_ms": _percentile(totals, 95)}
    (out / "hands.md").write_text("\n".join(lines) + "\n")
    (out / "hands.json").write_text(json.dumps({**figures, "records": records}, indent=1,
                                               default=float))
    figures["lines"] = lines + ["", f"wrote {out / 'hands.md'}, hands.json"]
    figures["exit_status"] = 1 if internal else 0
    return figures
