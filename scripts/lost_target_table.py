#!/usr/bin/env python3
"""The lost-target acceptance table (issue 22) from a sweep of plans/lost-target-grid.toml.

Each faulted run is compared with the fault-free run of the same camera angle, seed and
controller: a run passes when it makes no more switches than the fault-free run and ends on the same
pre-compensator (`switches`, `final_q`: the sequence is cyclic, so that is the same sequence), its last-10-s
true-error RMS is within 1.25x of the fault-free run's or under 1 px, and at most 2 tracked
frames are more than 1 px off the disc (`identity_errors`).

    python3 scripts/lost_target_table.py runs/sweep-0001 [--markdown]
"""
import csv
import sys
from collections import defaultdict


def main(argv):
    if len(argv) < 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    rows = list(csv.DictReader(open(f"{argv[1]}/results.csv", newline="")))
    md = "--markdown" in argv
    key = lambda r: (r["camera.psi.initial"], r["seed"], r["controller.kind"])
    base = {key(r): r for r in rows if r["faults"] == "[]"}
    cases = []
    for r in rows:
        if r["faults"] not in cases:
            cases.append(r["faults"])
    # runs, pass, extra switch, RMS, identity, worst ratio, errors, [rms0], [rms], [lost], [identity]
    table = defaultdict(lambda: [0, 0, 0, 0, 0, 0.0, 0, [], [], [], []])
    for r in rows:
        if r["faults"] == "[]":
            continue
        b = base.get(key(r))
        t = table[(r["faults"], r["controller.kind"])]
        t[0] += 1
        if b is None or r["error"] or b["error"]:
            t[6] += 1
            continue
        # The switch sequence is cyclic (S0 → S1 → …), so the same count and final S_q is the
        # same sequence; a fault over the whole run (case 9) has every switch "during" it.
        extra = int(r["switches"]) > int(b["switches"]) or r["final_q"] != b["final_q"]
        rms, rms0 = float(r["true_rms"]), float(b["true_rms"])
        ratio = rms / max(rms0, 1e-9)
        rms_bad = not (rms <= 1.25 * rms0 or rms < 1.0)
        ident = int(r["identity_errors"]) > 2
        t[1] += not (extra or rms_bad or ident)
        t[2] += extra
        t[3] += rms_bad
        t[4] += ident
        t[5] = max(t[5], ratio)
        t[7].append(rms0)
        t[8].append(rms)
        t[9].append(int(r["lost_frames"]))
        t[10].append(int(r["identity_errors"]))
    ctrls = []
    for r in rows:
        if r["controller.kind"] not in ctrls:
            ctrls.append(r["controller.kind"])
    head = ["case", "controller", "runs", "pass", "extra switch", "RMS > 1.25x", "identity > 2", "worst RMS ratio",
            "median RMS px (fault-free -> faulted)", "lost frames (mean)", "identity errors (max)", "errors"]
    med = lambda v: sorted(v)[len(v) // 2] if v else float("nan")
    sep = " | " if md else "  "
    if md:
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
    else:
        print(sep.join(head))
    for i, case in enumerate(c for c in cases if c != "[]"):
        for c in ctrls:
            t = table[(case, c)]
            cells = [f"{i + 1}", c, str(t[0]), str(t[1]), str(t[2]), str(t[3]), str(t[4]), f"{t[5]:.3f}",
                     f"{med(t[7]):.3f} -> {med(t[8]):.3f}", f"{sum(t[9]) / max(len(t[9]), 1):.0f}",
                     str(max(t[10], default=0)), str(t[6])]
            print(("| " + " | ".join(cells) + " |") if md else sep.join(cells))
    print()
    for i, case in enumerate(c for c in cases if c != "[]"):
        print(f"{'- ' if md else ''}case {i + 1}: {case}")
    bad = sum(t[0] - t[1] for t in table.values())
    print(f"\n{bad} of {sum(t[0] for t in table.values())} faulted runs fail")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
