"""`unicontact bench table1`: the paper's Table 1 (§5.1) on our procedural bench set.

For each hand, the same seeded tasks (bench/objects.py: primitives, superquadrics, random
convex and non-convex shapes, 6-14 cm, uniform and single-view Kinect-like partial
clouds; lift / push / twist / combined wrenches) go through one ContactSynthesizer.
K per hand: panda_hand 2, kinova_kg3 3, allegro 3, m_allegro 3 (the paper does not give
K; 3 fingertips is its usual setting, and the parallel gripper has 2).

Figures per hand (interfaces.md §4):
    SR            verified successes / tasks: the pipeline says success AND the independent
                  checker (bench/checks.py: own FK, wrench sum, cone test, penetration
                  against the true SDF) accepts every check of interfaces.md §2
    sim_SR        claimed successes MuJoCo holds / tasks (simcheck: the robot pressing by
                  the planned forces on the bench shape, -wrench for 1 s; --no-sim: nan)
    OT_ms         mean refinement (optimization) time of the verified successes [ms]
    OD            mean optimization distance of the verified successes [m]
    ik_ms_p50     median IK time over all tasks [ms]
    total_ms_p50 / total_ms_p95   pipeline time per task over all tasks [ms] (timing_ms.total,
                  process start-up and model loading excluded; checker time excluded)
plus claimed_SR, false_successes (claimed but rejected by the checker), failed_checks and
status counts, SR on uniform / partial clouds. Top-level p50_ms / p95_ms: total time per
task over every hand. Writes table1.md, table1.json and table1.png to --out-dir.

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..scenarios.hands import CONTACTS_PER_HAND, DEFAULT_HANDS

# Paper Table 1 (UniContact "Ours" row, then UniGrasp): SR, OT [s], OD (units not stated).
PAPER = {"panda_hand": {"ours": (0.87, 0.034, 0.046), "unigrasp": (0.87, 0.089, 0.100)},
         "kinova_kg3": {"ours": (0.87, 0.044, 0.053), "unigrasp": (0.75, 0.080, 0.122)},
         "allegro": {"ours": (0.96, 0.016, 0.093), "unigrasp": (0.70, 0.035, 0.138)},
         "m_allegro": {"ours": (0.97, 0.010, 0.088), "unigrasp": (0.87, 0.046, 0.164)}}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--init", choices=("heuristic", "random", "network"),
                        default="heuristic",
                        help="contact initializer (default heuristic: the robot-aware "
                             "non-learned one; random: uniform in the regions)")
    parser.add_argument("--hands", default=",".join(DEFAULT_HANDS),
                        help="comma-separated robots (default %(default)s)")
    parser.add_argument("--num-tasks", type=int, default=40,
                        help="tasks per hand, the same for every hand (default 40)")
    parser.add_argument("--partial-fraction", type=float, default=0.25,
                        help="fraction of tasks with a single-view noisy cloud (default 0.25)")
    parser.add_argument("--points", type=int, default=2048, help="cloud size (default 2048)")
    parser.add_argument("--time-budget", type=float, default=None,
                        help="per-task pipeline time budget [s] (default: the pipeline's)")
    parser.add_argument("--no-sim", action="store_true",
                        help="skip the MuJoCo outcome check (sim SR reads nan)")
    parser.add_argument("--out-dir", default="bench_out/table1",
                        help="Markdown, JSON and PNG go here (default %(default)s)")


def _percentile(values, q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if len(values) else float("nan")


def run_hand(hand: str, tasks, init: str, time_budget: float | None = None,
             sim: bool = True) -> dict:
    """Run every task on one hand; figures as in the module doc, plus per-task records
    (sim_held: MuJoCo's verdict on a claimed success, None otherwise or without `sim`)."""
    import numpy as np

    from ..pipeline import ContactSynthesizer, SynthesisConfig
    from ..robots import load_robot
    from ..simcheck import simulate_claim
    from ..scenarios.checks import check_result

    K = CONTACTS_PER_HAND.get(hand, 3)
    robot = load_robot(hand)
    config = SynthesisConfig(num_contacts=K, init=init)
    if time_budget is not None:
        from dataclasses import replace
        config = replace(config, time_budget_s=float(time_budget))
    synth = ContactSynthesizer(robot, config)
    synth.initializer(init)   # built (a network's weights loaded) before any task is timed
    records = []
    for task in tasks:
        result = synth.synthesize(task.cloud, task.wrench, seed=task.seed)
        res = result.to_json()
        failures: list[str] = []
        held = None
        if result.success:
            report = check_result(res, robot.urdf_path, robot.floating_base,
                                  task.object.signed_distance, mu=config.mu,
                                  com=task.cloud.com, num_contacts=K)
            failures = report.failures
            if sim:
                held = simulate_claim(res, hand, task.object.shape, task.wrench, config.mu,
                                      task.cloud.com).held
        records.append(dict(object=task.object.name, kind=task.object.kind, task=task.task_name,
                            partial=task.partial, status=result.status, claimed=result.success,
                            verified=result.success and not failures, failures=failures,
                            sim_held=held,
                            timing_ms=res["timing_ms"], od=res["optimization_distance"],
                            message=result.message[:200]))
    ok = [r for r in records if r["verified"]]
    status: dict[str, int] = {}
    checks: dict[str, int] = {}
    for r in records:
        status[r["status"]] = status.get(r["status"], 0) + 1
        for f in r["failures"]:
            tag = f.split(":", 1)[0]
            checks[tag] = checks.get(tag, 0) + 1

    def rate(sel):
        return float(np.mean([r["verified"] for r in sel])) if sel else float("nan")

    totals = [r["timing_ms"]["total"] for r in records]
    return {
        "SR": rate(records),
        "sim_SR": (float(np.mean([bool(r["sim_held"]) for r in records]))
                   if sim and records else float("nan")),
        "OT_ms": float(np.mean([r["timing_ms"]["optimization"] for r in ok])) if ok else float("nan"),
        "OD": float(np.mean([r["od"] for r in ok])) if ok else float("nan"),
        "ik_ms_p50": _percentile([r["timing_ms"]["ik"] for r in records], 50),
        "total_ms_p50": _percentile(totals, 50),
        "total_ms_p95": _percentile(totals, 95),
        "n": len(records),
        "K": K,
        "claimed_SR": float(np.mean([r["claimed"] for r in records])) if records else float("nan"),
        "false_successes": sum(r["claimed"] and not r["verified"] for r in records),
        "SR_uniform": rate([r for r in records if not r["partial"]]),
        "SR_partial": rate([r for r in records if r["partial"]]),
        "status": status,
        "failed_checks": checks,
        "records": records,
    }


def _markdown(figures: dict) -> list[str]:
    hands = figures["hands"]
    lines = [f"# Table 1 (init = {figures['init']}, {figures['num_tasks']} tasks per hand, "
             f"seed {figures['seed']}, partial fraction {figures['partial_fraction']})", "",
             "| hand | K | n | SR | sim SR | claimed SR | false succ. | OT [ms] | OD [m] "
             "| IK p50 [ms] | total p50 [ms] | total p95 [ms] | SR uniform | SR partial |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, h in hands.items():
        lines.append(f"| {name} | {h['K']} | {h['n']} | {h['SR']:.2f} | {h['sim_SR']:.2f} | "
                     f"{h['claimed_SR']:.2f} | "
                     f"{h['false_successes']} | {h['OT_ms']:.1f} | {h['OD']:.4f} | "
                     f"{h['ik_ms_p50']:.1f} | {h['total_ms_p50']:.1f} | {h['total_ms_p95']:.1f} | "
                     f"{h['SR_uniform']:.2f} | {h['SR_partial']:.2f} |")
    lines += ["", "Failures per hand (pipeline status counts; checks the independent checker "
              "rejected among claimed successes):", ""]
    for name, h in hands.items():
        lines.append(f"- {name}: status {h['status']}; rejected checks {h['failed_checks'] or '{}'}")
    lines += ["", "Paper Table 1 for reference (SR, OT [s], OD; the paper's OD units are not "
              "stated; its objects, clouds and wrenches differ from ours):", "",
              "| hand | UniContact SR | OT [s] | OD | UniGrasp SR | OT [s] | OD |",
              "|---|---|---|---|---|---|---|"]
    for name in hands:
        if name in PAPER:
            o, u = PAPER[name]["ours"], PAPER[name]["unigrasp"]
            lines.append(f"| {name} | {o[0]} | {o[1]} | {o[2]} | {u[0]} | {u[1]} | {u[2]} |")
    return lines


def _plot(figures: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hands = list(figures["hands"])
    h = figures["hands"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    x = range(len(hands))
    axes[0].bar(x, [h[n]["SR"] for n in hands], label="ours (verified)")
    axes[0].plot(x, [PAPER.get(n, {}).get("ours", (float("nan"),))[0] for n in hands], "k_",
                 markersize=20, label="paper")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_title("SR")
    axes[0].legend(fontsize=7)
    axes[1].bar(x, [h[n]["OT_ms"] for n in hands])
    axes[1].set_title("OT [ms]")
    axes[2].bar(x, [h[n]["OD"] * 1e3 for n in hands])
    axes[2].set_title("OD [mm]")
    axes[3].boxplot([[r["timing_ms"]["total"] for r in h[n]["records"]] for n in hands],
                    whis=(5, 95))
    axes[3].set_xticks(range(1, len(hands) + 1), hands, rotation=20, fontsize=8)
    axes[3].set_title("total time per task [ms]")
    for ax in axes[:3]:
        ax.set_xticks(list(x), hands, rotation=20, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> dict:
    from unicontact_perception.errors import InvalidInput

    from ..scenarios.objects import bench_tasks

    hands = [h.strip() for h in args.hands.split(",") if h.strip()]
    if not hands:
        raise InvalidInput("--hands lists no robot")
    if args.num_tasks < 1:
        raise InvalidInput(f"--num-tasks must be >= 1, got {args.num_tasks}")
    seed = int(getattr(args, "seed", 0) or 0)
    tasks = bench_tasks(args.num_tasks, seed=seed, partial_fraction=args.partial_fraction,
                        num_points=args.points)
    sim = not getattr(args, "no_sim", False)
    per_hand = {hand: run_hand(hand, tasks, args.init, args.time_budget, sim) for hand in hands}
    totals = [r["timing_ms"]["total"] for h in per_hand.values() for r in h["records"]]
    figures = {"init": args.init, "seed": seed, "num_tasks": args.num_tasks,
               "partial_fraction": args.partial_fraction, "hands": per_hand,
               "p50_ms": _percentile(totals, 50), "p95_ms": _percentile(totals, 95)}
    lines = _markdown(figures)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    (out / "table1.json").write_text(json.dumps(figures, indent=1, default=float))
    _plot(figures, out / "table1.png")
    for h in per_hand.values():   # per-task records stay in the files, not in --json
        h.pop("records")
    figures["lines"] = lines + ["", f"wrote {out / 'table1.md'}, table1.json, table1.png"]
    figures["out_dir"] = str(out)
    return figures
