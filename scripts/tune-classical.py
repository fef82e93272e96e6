#!/usr/bin/env python3
# Grid search of a classical planner's parameters on the TUNING maps only (learning seeds,
# uuv_lab::seeds::tuning_seed; never the evaluation seeds): one `uuv-lab eval --tuning-maps`
# per grid point, with the base parameter file and the point's keys overridden, and one table
# row per point (success per obstacle count, mean path cost, mean |yaw change|). docs/baselines.md.
#
#   scripts/tune-classical.py vfh 'safety_distance_m=3,5,8' 'threshold_high=1.5,2,3' \
#       [--maps 60] [--obstacles 30,50,80] [--bin target/release/uuv-lab] [--base FILE]
import argparse, itertools, json, os, subprocess, sys, tempfile

ap = argparse.ArgumentParser()
ap.add_argument("policy", choices=["vfh", "apf"])
ap.add_argument("grid", nargs="*", help="KEY=V1,V2,... (TOML values)")
ap.add_argument("--maps", type=int, default=60)
ap.add_argument("--obstacles", default="30,50,80")
ap.add_argument("--bin", default="target/release/uuv-lab")
ap.add_argument("--base", help="base parameter file (default config/policies/POLICY.toml)")
ap.add_argument("--threads", type=int, default=0)
a = ap.parse_intermixed_args()
base = open(a.base or f"config/policies/{a.policy}.toml").read().splitlines()
axes = [(k, v.split(",")) for k, v in (g.split("=", 1) for g in a.grid)]
keys = [k for k, _ in axes]
print("| " + " | ".join(keys) + " | " + " | ".join(f"success {n}" for n in a.obstacles.split(",")) + " | mean success | path cost | mean abs yaw change |")
print("|" + "---|" * len(keys) + "---:|" * (len(a.obstacles.split(",")) + 3))
for point in itertools.product(*[vs for _, vs in axes]):
    lines = [l for l in base if l.split("=")[0].strip().lstrip("# ") not in keys]
    lines += [f"{k} = {v}" for k, v in zip(keys, point)]
    with tempfile.TemporaryDirectory() as d:
        params = os.path.join(d, "params.toml")
        open(params, "w").write("\n".join(lines) + "\n")
        cmd = [a.bin, "eval", "--tuning-maps", "--obstacles", a.obstacles, "--maps", str(a.maps),
               "--policy", a.policy, "--policy-params", params, "--out", os.path.join(d, "out")]
        if a.threads:
            cmd += ["--threads", str(a.threads)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"| {' | '.join(point)} | failed: {r.stderr.strip()} |")
            continue
        rep = json.load(open(os.path.join(d, "out", "results.json")))
    g = rep["groups"]
    s = [x["success_pct"] for x in g]
    pc = [x["mean_path_cost_m"] for x in g if x["mean_path_cost_m"] is not None]
    yaw = sum(x["mean_abs_yaw_delta_deg"] for x in g) / len(g)
    print(f"| {' | '.join(point)} | " + " | ".join(f"{v:.1f} %" for v in s)
          + f" | {sum(s) / len(s):.1f} % | {sum(pc) / max(len(pc), 1):.1f} m | {yaw:.2f} deg |", flush=True)
