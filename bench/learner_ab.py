"""Times `indrive bench learner` of two builds in one run, alternating, so that both see
the same machine: `python bench/learner_ab.py OLD NEW --rounds 4 -- --preset cpu`.
Prints each round and the median update time of each build, and NEW's speed-up; and, where
both builds report them, how far NEW's losses and statistics of the first two updates (the
same seeded batches) are from OLD's."""

import argparse
import json
import statistics
import subprocess
import sys


def one(binary, args):
    out = subprocess.run(
        [binary, "bench", "learner", "--json", *args],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def figure_gap(old, new):
    """The largest relative difference between two builds' first-update figures, and its
    name; None where either build reports none."""
    if not old.get("figures") or not new.get("figures"):
        return None
    worst = (0.0, "")
    for i, (a, b) in enumerate(zip(old["figures"], new["figures"])):
        for k in sorted(set(a) & set(b)):
            gap = abs(a[k] - b[k]) / max(abs(a[k]), 1e-3)
            if gap >= worst[0]:
                worst = (gap, f"update {i + 1} {k}: {a[k]:.6g} against {b[k]:.6g}")
        missing = sorted(set(a) ^ set(b))
        if missing:
            print(f"update {i + 1}: figures in one build only: {', '.join(missing)}")
    return worst


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--rounds", type=int, default=4)
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    a = p.parse_args(argv[:cut])
    args = argv[cut + 1:]
    runs = {"old": [], "new": []}
    for r in range(a.rounds):
        for name, binary in (("old", a.old), ("new", a.new)):
            v = one(binary, args)
            runs[name].append(v)
            parts = ", ".join(f"{q['part']} {q['ms']:.0f}" for q in v["parts"])
            print(f"round {r + 1} {name}: {v['update_ms']:.1f} ms ({parts}); "
                  f"{v['ops']} operations, {v['gflop']:.2f} GFLOP, floor {v['floor_ms']:.0f} ms",
                  flush=True)
    gap = figure_gap(runs["old"][0], runs["new"][0])
    if gap is not None:
        print(f"largest difference of the first updates' figures: {gap[0]:.2e} ({gap[1]})")
    med = {k: statistics.median(x["update_ms"] for x in v) for k, v in runs.items()}
    floor = statistics.median(x["floor_ms"] for x in runs["new"])
    print(f"median update: old {med['old']:.1f} ms, new {med['new']:.1f} ms: "
          f"{med['old'] / med['new']:.2f}x; new at {med['new'] / floor:.2f}x its floor")
    json.dump({"old_ms": med["old"], "new_ms": med["new"], "speedup": med["old"] / med["new"],
               "floor_ms": floor, "args": args,
               "figure_gap": None if gap is None else gap[0]}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
