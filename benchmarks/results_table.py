"""Write benchmarks/RESULTS.md from the core benchmark JSON files in benchmarks/results/.

    python benchmarks/results_table.py benchmarks/results/core_h100.json benchmarks/results/core_cpu.json
"""

from __future__ import annotations

import json
import os
import sys


def _f(x):
    return "-" if x is None else f"{x:.3g}"


def table(path):
    r = json.load(open(path))
    rows = r["rows"]
    lines = [
        f"### {r['device']} ({r['platform']}), {r['dtype']}",
        "",
        f"jax {r['jax_version']}, mujoco {r.get('mujoco_version')}, mujoco-mjx {r.get('mujoco_mjx_version')}, "
        f"jaxvm formulation `{r.get('jaxvm_implementation')}`; {r['system']['name']} "
        f"({r['system']['bodies']} bodies, nv = {r['system']['nv']}); dt = {r['dt']} s; median of "
        f"{r['reps']} repetitions. Source: `benchmarks/results/{os.path.basename(path)}`.",
        "",
        "| batch | K | jaxvm FD evals/s | FD before (evals/s) | jaxvm RK4 steps/s | MJX RK4 steps/s | RK4 / MJX |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        ratio = row.get("ratio_rk4_vs_mjx")
        lines.append(
            f"| {row['batch']} | {row['steps_per_call']} | {_f(row['fd_evals_per_s'])} | "
            f"{_f(row.get('baseline_fd_evals_per_s'))} | {_f(row['rk4_steps_per_s'])} | "
            f"{_f(row.get('mjx_steps_per_s'))} | {'-' if ratio is None else f'{ratio:.1f}x'} |")
    b = r.get("best")
    if b is None:  # a run cut off before it wrote its summary
        lines += ["", "No best-of-series summary: the run was cut off after the batches above."]
        b = {"fd_evals_per_s": max(row["fd_evals_per_s"] for row in rows),
             "rk4_steps_per_s": max(row["rk4_steps_per_s"] for row in rows)}
    lines += ["", f"Best of each series: forward dynamics {_f(b['fd_evals_per_s'])} evals/s"]
    if "baseline_fd_evals_per_s" in b:
        lines[-1] += (f" (before this optimisation {_f(b['baseline_fd_evals_per_s'])}, "
                      f"{b['fd_evals_per_s'] / b['baseline_fd_evals_per_s']:.1f}x)")
    lines[-1] += f"; jaxvm RK4 {_f(b['rk4_steps_per_s'])} env-steps/s"
    if "mjx_steps_per_s" in b:
        lines[-1] += (f"; MJX RK4 {_f(b['mjx_steps_per_s'])} env-steps/s; best jaxvm RK4 over best MJX "
                      f"**{b['ratio_best_rk4_vs_best_mjx']:.1f}x**")
    lines[-1] += "."
    if "agreement_with_mjx" in r:
        a = r["agreement_with_mjx"]
        lines += ["", f"Same system check (batch {a['batch']}, {a['steps']} steps): max |qpos difference| "
                  f"{a['max_abs_qpos_diff']:.2g}, max |qvel difference| {a['max_abs_qvel_diff']:.2g} "
                  f"(max |qvel| {a['max_abs_qvel']:.2g})."]
    comp = [(row["batch"], row.get("fd_compile_s"), row.get("rk4_compile_s"), row.get("mjx_compile_s")) for row in rows]
    lines += ["", f"Compile times (s; {r.get('compile_note', '')}) per batch: "
              + ", ".join(f"{B}: FD {_f(a)} / RK4 {_f(c)} / MJX {_f(d)}" for B, a, c, d in comp) + "."]
    if r.get("stopped_early"):
        lines += ["", f"Stopped early: {r['stopped_early']}."]
    return "\n".join(lines)


MARKER = "<!-- tables below are written by benchmarks/results_table.py -->"


def main(paths):
    """Rewrite the tables of RESULTS.md, keeping the hand-written text above MARKER."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "RESULTS.md")
    head = ["# Benchmarks", "",
            "Produced by `benchmarks/core.py` (method in `benchmarks/README.md`); written by "
            "`benchmarks/results_table.py`. Ratios are jaxvm RK4 env-steps/s over MJX RK4 env-steps/s "
            "at the same batch size, and best over best.", ""]
    if os.path.exists(path):
        old = open(path).read()
        if MARKER in old:
            head = [old.split(MARKER)[0].rstrip("\n"), ""]
    text = "\n".join(head + [MARKER, ""] + [table(p) + "\n" for p in paths])
    with open(path, "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
