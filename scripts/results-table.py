#!/usr/bin/env python3
# Regenerates results/README.md from the results.json files written by `uuv-lab eval` (no hand-copied numbers).
import json
P = {30: (100, 142.66, 1006.5), 50: (99, 143.52, 1029.33), 80: (95, 145.36, 1051.17)}
out = ["# Measured results", "",
"Written by `uuv-lab eval` (docs/evaluation.md); this table is generated from the `results.json` files in",
"this folder. Statistical experiment: 300 random maps per obstacle count (evaluation seeds 0..300, never",
"used for learning), noise-free sonar, 600 s limit. Decision time: the policy's `decide()` only, one core per",
"mission, two missions at a time on this 2-core machine.", "",
"Commands (release build, from the repository root):", "", "```sh"]
# Result folder -> (policy, extra arguments).
RUNS = {"cnn": ("cnn", " --model models/static.safetensors"), "cnn-paper-scale": ("cnn", " --model models/paper-scale.safetensors"),
        "expert": ("expert", ""), "vfh": ("vfh", ""), "apf": ("apf", ""), "gap": ("gap", ""),
        "straight": ("straight", ""), "drl": ("drl", " --model models/drl.safetensors"),
        "drl-moving": ("drl", " --model models/drl-moving.safetensors")}
for d, (p, extra) in RUNS.items():
    out.append(f"uuv-lab eval --obstacles 30,50,80 --maps 300 --policy {p}{extra} --out results/{d}")
for d in ["cnn", "cnn-paper-scale", "expert"]:
    p, extra = RUNS[d]
    out.append(f"uuv-lab eval --scenarios scenarios --policy {p}{extra} --out results/{d}-scenarios")
out += ["```", "",
"| policy | obstacles | success | avg decision time | avg path cost | collisions | timeouts | out of map | mean abs yaw change | yaw reversals / km | closest approach | wall time (900 missions) |",
"|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
for n in (30, 50, 80):
    s, t, c = P[n]
    out.append(f"| paper (Table 1) | {n} | {s} % | {t} ms | {c} m | | | | | | | |")
names = {"cnn": "CNN, static-trained (models/static.safetensors)", "cnn-paper-scale": "CNN, paper scale (models/paper-scale.safetensors)", "expert": "expert (privileged planner)", "vfh": "classical: VFH+ (config/policies/vfh.toml)", "apf": "classical: potential field (config/policies/apf.toml)", "gap": "classical: gap follower", "straight": "classical: straight to target", "drl": "DRL: double DQN (models/drl.safetensors)", "drl-moving": "DRL: double DQN, moving mix (models/drl-moving.safetensors)"}
for p in RUNS:
    r = json.load(open(f"results/{p}/results.json"))
    for g in r["groups"]:
        pc = "-" if g["mean_path_cost_m"] is None else f'{g["mean_path_cost_m"]:.1f} m'
        out.append(f'| {names[p]} | {g["obstacles"]} | {g["success_pct"]:.1f} % | {g["mean_decision_ms"]:.4f} ms | {pc} | {g["collisions"]} | {g["timeouts"]} | {g["out_of_map"]} | {g["mean_abs_yaw_delta_deg"]:.2f} deg | {g["yaw_reversals_per_km"]:.2f} | {g["min_clearance_m"]:.1f} m | {r["wall_s"]:.1f} s |')
out += ["", "Designed scenarios (`scenarios/`; the CNN was trained on 30-obstacle static maps only):", "",
"| policy | scenario | outcome | path | duration | closest approach | mean decision time |", "|---|---|---|---:|---:|---:|---:|"]
for p in ["cnn", "cnn-paper-scale", "expert"]:
    r = json.load(open(f"results/{p}-scenarios/results.json"))
    for m in r["missions"]:
        out.append(f'| {p} | {m["scenario"]} | {m["outcome"]} | {m["path_length_m"]:.1f} m | {m["duration_s"]:.0f} s | {m["min_clearance_m"]:.1f} m | {m["mean_decision_ns"]/1e6:.4f} ms |')
DYN = [("cnn", "CNN (models/static.safetensors, static-trained)", " --model models/static.safetensors"),
       ("cnn-paper-scale", "CNN, paper scale (models/paper-scale.safetensors, static-trained)", " --model models/paper-scale.safetensors"),
       ("cnn-motion", "CNN, motion-aware (models/motion.safetensors: predicted scans, trained on moving worlds)", " --model models/motion.safetensors"),
       ("expert", "expert (knows every velocity; near obstacles at any bearing)", ""),
       ("expert-swath-only", "expert, swath only (velocities of what the swath showed)", " --expert-config config/expert/swath-only.toml"),
       ("expert-swath-only-long", "expert, swath only, 60 s memory, 24 s horizon (true velocities)", " --expert-config config/expert/swath-only-long.toml"),
       ("expert-tracked", "expert on the tracker's estimates (only what the scans showed)", " --expert-config config/expert/tracked.toml"),
       ("expert-assume-static", "expert, blind to velocities (plans a static world)", " --expert-config config/expert/assume-static.toml"),
       ("vfh", "classical: VFH+ (config/policies/vfh.toml)", ""),
       ("apf", "classical: potential field (config/policies/apf.toml)", ""),
       ("gap", "classical: gap follower", ""), ("straight", "classical: straight to target", ""),
       ("drl", "DRL: double DQN (models/drl.safetensors, static-trained)", " --model models/drl.safetensors"),
       ("drl-moving", "DRL: double DQN (models/drl-moving.safetensors, trained on a mix with moving obstacles)", " --model models/drl-moving.safetensors")]
out += ["", "Dynamic statistical experiment (docs/evaluation.md, \"Dynamic maps\"): the same 300 maps per group (evaluation",
"seeds 0..300), 60 rectangles of which 30 move in random directions at the given speed (8 kn = 4.12 m/s, the",
"paper's), reflected at the map edges:", "", "```sh"]
dyn = {p: json.load(open(f"results/dynamic/{p}/results.json")) for p, _, _ in DYN}
for p, _, extra in DYN:
    fs = " --analyse-collisions" if dyn[p]["groups"][0].get("foresight") else ""
    out.append(f"uuv-lab eval --obstacles 60 --moving 30 --moving-speed-mps 0,1,2,3,4.115555555555556 --maps 300 --policy {p.split('-')[0]}{extra}{fs} --out results/dynamic/{p}")
out.append("```")
speeds = [g["group"].split(" at ")[1] for g in dyn["cnn"]["groups"]]
out += ["", "| policy | " + " | ".join(f"success, obstacles at {v}" for v in speeds) + " |", "|---|" + "---:|" * len(speeds)]
for p, name, _ in DYN:
    out.append(f"| {name} | " + " | ".join(f'{g["success_pct"]:.1f} %' for g in dyn[p]["groups"]) + " |")
out += ["", "Decision times in these dynamic runs are wall time of `decide()` while the machine was shared (the",
"collision analysis replays missions on the other core, other jobs ran): they are not speed figures. The",
"expert's rollouts take ~1-2 ms per decision on an idle core; the CNN's batch-1 latency is in the README's",
"benchmarks."]
out += ["", f"At {speeds[-1]}:", "", "| policy | success | collisions | timeouts | out of map | avg path cost | mean abs yaw change | yaw reversals / km | avg decision time |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
for p, name, _ in DYN:
    g = dyn[p]["groups"][-1]
    pc = "-" if g["mean_path_cost_m"] is None else f'{g["mean_path_cost_m"]:.1f} m'
    out.append(f'| {name} | {g["success_pct"]:.1f} % | {g["collisions"]} | {g["timeouts"]} | {g["out_of_map"]} | {pc} | {g["mean_abs_yaw_delta_deg"]:.2f} deg | {g["yaw_reversals_per_km"]:.2f} | {g["mean_decision_ms"]:.4f} ms |')
out += ["", "Collisions by foresight (`--analyse-collisions`, docs/evaluation.md \"What is physically possible\"): of the",
"collisions, how many were with an obstacle no beam had returned from before contact (never seen), how many",
"an omniscient planner taking over at the first sighting still hit (seen too late), and the rest (avoidable);",
"*unforeseeable* is never seen + seen too late, as a share of all missions (groups without collisions are",
"not listed).", "",
"| policy | speed | success | collisions | never seen | seen too late | avoidable | unforeseeable | success + unforeseeable |",
"|---|---|---:|---:|---:|---:|---:|---:|---:|"]
for p, name, _ in DYN:
    for g in dyn[p]["groups"]:
        f = g.get("foresight")
        if not f:
            continue
        u = 100.0 * (f["unseen"] + f["late"]) / g["missions"]
        out.append(f'| {name} | {g["group"].split(" at ")[1]} | {g["success_pct"]:.1f} % | {f["analysed"]} | {f["unseen"]} | {f["late"]} | {f["avoidable"]} | {u:.1f} % | {min(100.0, g["success_pct"] + u):.1f} % |')
out += ["", "Figures: `cnn/results.png` (success and path cost next to the paper's), `cnn/failures.png` (the failed",
"missions' tracks), `cnn-scenarios/tracks.png`, and the same for the other policies. `compare/static-1.png`,",
"`compare/static-2.png` and `compare/dynamic.png`: the CNN, VFH+, the potential field, the gap follower and the",
"expert flown on each designed scenario, every track over the map and every yaw-change curve (the paper's",
"Figures 5 and 6), from `uuv-lab compare --scenario scenarios/S.toml --policies cnn,vfh,apf,gap,expert --model",
"models/static.safetensors --png results/compare/S.png` (the static-trained CNN). VFH+ and the potential field were tuned on learning maps only (`docs/baselines.md`).", ""]
SUITES = [("static", "CNN, models/static.safetensors (static-trained)"), ("paper-scale", "CNN, models/paper-scale.safetensors"),
          ("motion", "CNN, models/motion.safetensors"), ("motion-paper-scale", "CNN, models/motion-paper-scale.safetensors (the default: models/default.safetensors)"),
          ("drl", "double DQN, models/drl.safetensors"), ("drl-moving", "double DQN, models/drl-moving.safetensors")]
out += ["Evaluation suites (docs/evaluation.md, \"The evaluation suite\"): every shipped model through `uuv-lab suite`",
"(Table 1, rotated rectangles, the dynamic speeds, the Table 1 maps through the noisy sonar, the designed scenarios;",
"300 maps per group):", "", "```sh"]
suites = {}
for m, _ in SUITES:
    policy = "drl" if m.startswith("drl") else "cnn"
    out.append(f"uuv-lab suite --policy {policy} --model models/{m}.safetensors --out results/suite/{m}")
    suites[m] = json.load(open(f"results/suite/{m}/suite.json"))
out.append("```")
cols = []
for sec in suites["motion"]["sections"]:
    for g in sec["groups"]:
        cols.append((sec["name"], g["group"]))
def short(sec, g):
    if sec == "dynamic":
        return "dyn " + g.split(" at ")[1]
    if sec == "scenarios":
        return "scenarios"
    return f"{sec} {g.split(' ')[0]}"
out += ["", "| model | " + " | ".join(short(s_, g) for s_, g in cols) + " |", "|---|" + "---:|" * len(cols)]
for m, name in SUITES:
    row = []
    for s_, gname in cols:
        sec = next(x for x in suites[m]["sections"] if x["name"] == s_)
        g = next(x for x in sec["groups"] if x["group"] == gname)
        row.append(f'{g["success_pct"]:.1f} %')
    out.append(f"| {name} | " + " | ".join(row) + " |")
out += ["", "Success per group; the scenarios column is the share of `static-1`, `static-2` and `dynamic` reached. Full",
"tables (decision time, path cost, yaw, clearance, collision analysis) in each `suite.md`.", "",
"Which model is the default (docs/evaluation.md, \"Which model is the default\"): per policy, the best mean success",
"over all the suite's groups. `uuv-lab rank-suites` writes the ranking to `suite/ranking.md`; `uuv-lab rank-suites",
"--check` (a test in CI) fails unless `models/default.safetensors` has the bytes of the best `cnn` suite's model",
"and `models/drl.safetensors` those of the best `drl` suite's.", "",
"The `cnn`, `cnn-scenarios`, `dynamic/cnn` and `compare` folders and `suite/static` were made with the static-trained",
"model while it was `models/default.safetensors`; it is now `models/static.safetensors`, the same bytes, and their",
"reports and the commands above name it so.", ""]
open("results/README.md", "w").write("\n".join(out))
