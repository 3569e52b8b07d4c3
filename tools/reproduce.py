#!/usr/bin/env python3
"""Reproduce the paper's figures: run the scenes, then write docs/reproduction.md.

    python3 tools/reproduce.py [--replicates N] [--jobs J] [--only NAME,...]
                               [--runs DIR] [--reuse] [--report-only] [--set K=V]

`make reproduce` runs it with the paper's five replicates. Each scene of
scenes/ (one per figure of the paper) runs with `build/ibm run SCENE
--replicates N --jobs J --quiet` into DIR/NAME (default out/reproduce);
--reuse keeps the runs that finished before (their wall time is read back
from DIR/NAME/wall.txt), --report-only runs nothing. The report reads each
replicate's stats.csv and detachment.csv, tabulates the paper's metrics
as mean and sample standard deviation over the replicates, checks the
paper's trends (each check says what it compares and what came out), fits a
lognormal to the detached cluster volumes, draws plots with gnuplot (skipped,
with a note, where gnuplot is absent) and copies the runner's own renders.

Only the Python standard library; gnuplot is a documentation tool here, not
a dependency of the kernel.
"""
import argparse
import csv
import math
import os
import platform
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IBM = os.path.join(ROOT, "build", "ibm")
DOCS = os.path.join(ROOT, "docs")
IMG = os.path.join(DOCS, "img")

# name, scene file, extra --set overrides, figure
SCENES = [
    ("fig3", "fig3.ini", [], "3"),
    ("fig4_dlow_klow", "fig4_delta_low_kappa_low.ini", [], "4-6"),
    ("fig4_dhigh_klow", "fig4_delta_high_kappa_low.ini", [], "4-6"),
    ("fig4_dlow_khigh", "fig4_delta_low_kappa_high.ini", [], "4-6"),
    ("fig4_dhigh_khigh", "fig4_delta_high_kappa_high.ini", [], "4-6"),
    # every cell of Fig. 7 grows at mu_max, and the overdamped relaxation then
    # takes thousands of steps per biological step: FIRE (docs/dem.md) is 6x cheaper
    ("fig7", "fig7.ini", ["mechanics.relaxation=fire"], "7"),
    ("fig8_shear0", "fig8_shear0.ini", [], "8-9"),
    ("fig8_shear108", "fig8_shear108.ini", [], "8-9"),
    ("fig8_shear144", "fig8_shear144.ini", [], "8-9"),
    # the film of the shear series, grown once per seed to day 4.6 (step 397,
    # the last before the flow), then sheared at each rate from its
    # checkpoint (FORKS below): the same bits as a run of each scene from
    # step 0 (tests/test_resume.c, test_fork), at a sixth of the cost
    ("fig10_grown", "fig10.ini", ["run.stop_time=397000"], "10-13"),
    ("fig10_shear_0.04", "fig10_shear_0.04.ini", [], "10-13"),
    ("fig10_shear_0.08", "fig10_shear_0.08.ini", [], "10-13"),
    ("fig10_shear_0.12", "fig10_shear_0.12.ini", [], "10-13"),
    ("fig10_shear_0.16", "fig10_shear_0.16.ini", [], "10-13"),
    ("fig10_shear_0.20", "fig10.ini", [], "10-13"),
    ("fig10_shear_0.24", "fig10_shear_0.24.ini", [], "10-13"),
    # the height series: one film per seed grown from height to height
    # (fig10_grown_H stops when it reaches H, [run] stop_height; each starts
    # from the last one's checkpoint), and each fig10_height_H sheared from
    # fig10_grown_H's (FORKS below); fig10_height_58 grows on from 48 um
    ("fig10_grown_18", "fig10_height_58.ini", ["run.stop_height=18e-6"], "10-13"),
    ("fig10_height_18", "fig10_height_18.ini", [], "10-13"),
    ("fig10_grown_28", "fig10_height_58.ini", ["run.stop_height=28e-6"], "10-13"),
    ("fig10_height_28", "fig10_height_28.ini", [], "10-13"),
    ("fig10_grown_38", "fig10_height_58.ini", ["run.stop_height=38e-6"], "10-13"),
    ("fig10_height_38", "fig10_height_38.ini", [], "10-13"),
    ("fig10_grown_48", "fig10_height_58.ini", ["run.stop_height=48e-6"], "10-13"),
    ("fig10_height_48", "fig10_height_48.ini", [], "10-13"),
    ("fig10_height_58", "fig10_height_58.ini", [], "10-13"),
]
# Figs. 10-13 again with seconds of flow: the runner's default relaxation lets
# the flow act about 1e-4 s per biological step, so the scenes above see
# milliseconds of shear in their day. Here each biological step gets 1 s of
# flow in backward-Euler steps of 0.5 s ([flow] implicit_dt, ibm_dem.h
# IMPLICIT STEPS), for 10 steps (10 s of flow; at about 35 s of CPU per
# second of flow on the 18 um film, the paper's full day is out of reach).
# The shear series uses the 18 um film (the 4.6-day film has 3.7x the
# agents), and goes past the paper's largest rate to find where it yields.
SECONDS_SETS = ["flow.mechanics_time=1", "flow.implicit_dt=0.5", "flow.duration=10000",
                "output.every=5"]   # dumps a few seconds into the flow, for the top's creep
SECONDS_SHEARS = [("fig10s_shear_%g" % r, r) for r in (0.04, 0.08, 0.12, 0.16, 0.2, 0.24, 0.3, 0.4, 0.5, 1, 2)]
SECONDS_HEIGHTS = [("fig10s_shear_0.2", 18), ("fig10s_height_28", 28)]  # 18 um: the 0.2 1/s run above
SCENES += [(name, "fig10_height_18.ini", SECONDS_SETS + ["flow.shear_rate=%g" % r], "10-13")
           for name, r in SECONDS_SHEARS]
SCENES += [("fig10s_height_28", "fig10_height_28.ini", SECONDS_SETS, "10-13")]

# runs that keep their final state (a checkpoint) for the runs of FORKS, and
# for each such run the run whose final state it starts from (`--from`)
CHECKPOINTED = {"fig10_grown", "fig10_grown_18", "fig10_grown_28", "fig10_grown_38", "fig10_grown_48"}
FORKS = {n: "fig10_grown" for n in ("fig10_shear_0.04", "fig10_shear_0.08", "fig10_shear_0.12",
                                     "fig10_shear_0.16", "fig10_shear_0.20", "fig10_shear_0.24")}
FORKS.update({"fig10_height_18": "fig10_grown_18", "fig10_grown_28": "fig10_grown_18",
              "fig10_height_28": "fig10_grown_28", "fig10_grown_38": "fig10_grown_28",
              "fig10_height_38": "fig10_grown_38", "fig10_grown_48": "fig10_grown_38",
              "fig10_height_48": "fig10_grown_48", "fig10_height_58": "fig10_grown_48"})

# Figs. 10-13 with NUFEB's integration under the flow (its inputs: steps of
# 10 s, each displacement cut to 10 nm; [flow] capped_dt), from the 4.6-day
# film of fig10_grown, for a day of flow: 100 steps per biological step
CAPPED_SETS = ["flow.mechanics_time=1000", "flow.capped_dt=10"]
CAPPED = [("fig10c_shear_0.2", 0.2), ("fig10c_shear_1", 1.0)]
SCENES += [(name, "fig10.ini", CAPPED_SETS + ["flow.shear_rate=%g" % r], "10-13") for name, r in CAPPED]
FORKS.update({name: "fig10_grown" for name, _ in CAPPED})

FIG4 = [("fig4_dlow_klow", "low", "low"), ("fig4_dhigh_klow", "high", "low"),
        ("fig4_dlow_khigh", "low", "high"), ("fig4_dhigh_khigh", "high", "high")]
FIG8 = [("fig8_shear0", 0), ("fig8_shear108", 108), ("fig8_shear144", 144)]
SHEARS = [("fig10_shear_0.04", 0.04), ("fig10_shear_0.08", 0.08), ("fig10_shear_0.12", 0.12),
          ("fig10_shear_0.16", 0.16), ("fig10_shear_0.20", 0.20), ("fig10_shear_0.24", 0.24)]
HEIGHTS = [("fig10_height_18", 18), ("fig10_height_28", 28), ("fig10_height_38", 38),
           ("fig10_height_48", 48), ("fig10_height_58", 58)]
DAY = 86400.0


# ---- running --------------------------------------------------------------

def resolved_seed(run_dir):
    """The [run] seed of a run, from its scene.resolved.ini."""
    with open(os.path.join(run_dir, "scene.resolved.ini")) as f:
        section = ""
        for line in f:
            line = line.split("#")[0].strip()
            if line.startswith("["):
                section = line.strip("[]")
            elif section == "run" and line.replace(" ", "").startswith("seed="):
                return line.split("=")[1].strip()
    raise SystemExit("reproduce: no [run] seed in %s/scene.resolved.ini" % run_dir)


def run_forks(name, scene, sets, args, out):
    """Each replicate of FORKS[name]'s run continued with this scene
    (`ibm run SCENE --from SRC`, the source's seed), --jobs at a time.
    Returns the worst exit code."""
    src = os.path.join(args.runs, FORKS[name])
    # (the runner writes DIR/rep-K for every --replicates N, N = 1 too)
    pairs = [(os.path.join(src, "rep-%d" % k), os.path.join(out, "rep-%d" % k)) for k in range(1, args.replicates + 1)]
    todo, running, rc = list(pairs), [], 0
    while todo or running:
        while todo and len(running) < args.jobs:
            s_dir, o_dir = todo.pop(0)
            cmd = [args.ibm, "run", os.path.join(ROOT, "scenes", scene), "--out", o_dir, "--quiet",
                   "--from", s_dir, "--seed", resolved_seed(s_dir)]
            if name in CHECKPOINTED:
                cmd += ["--checkpoint-every", "100000000"]   # its final state, for the next link of the chain
            for s in sets + args.set:
                cmd += ["--set", s]
            running.append(subprocess.Popen(cmd))
        running[0].wait()
        rc = max(rc, running.pop(0).returncode)
    return rc


def run_scene(name, scene, sets, args):
    out = os.path.join(args.runs, name)
    wall_file = os.path.join(out, "wall.txt")
    if args.report_only or (args.reuse and os.path.exists(wall_file)):
        return
    if os.path.exists(out):
        shutil.rmtree(out)
    print("reproduce: %s (%d replicates, %d jobs%s)" % (name, args.replicates, args.jobs,
          ", from the checkpoints of " + FORKS[name] if name in FORKS else ""), flush=True)
    t0 = time.time()
    if name in FORKS:
        rc = run_forks(name, scene, sets, args, out)
    else:
        cmd = [args.ibm, "run", os.path.join(ROOT, "scenes", scene), "--out", out, "--quiet",
               "--replicates", str(args.replicates), "--jobs", str(args.jobs)]
        if name in CHECKPOINTED:
            cmd += ["--checkpoint-every", "100000000"]   # a checkpoint at step 0 and at the end
        for s in sets + args.set:
            cmd += ["--set", s]
        rc = subprocess.call(cmd)
    wall = time.time() - t0
    if rc != 0:
        print("reproduce: %s failed (exit %d); its rows are marked" % (name, rc), file=sys.stderr)
    os.makedirs(out, exist_ok=True)
    with open(wall_file, "w") as f:
        f.write("%.1f %d %d %d\n" % (wall, args.replicates, args.jobs, rc))


# ---- reading --------------------------------------------------------------

def read_csv(path):
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return []
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            try:
                d[k] = float(v)
            except (TypeError, ValueError):
                d[k] = v
        out.append(d)
    return out


def fork_source(run_dir):
    """The run a run started from (`ibm run --from`), as its scene.resolved.ini says, or None."""
    try:
        with open(os.path.join(run_dir, "scene.resolved.ini")) as f:
            first = f.readline()
    except OSError:
        return None
    key = "the run started from the checkpoint of "
    return first.split(key, 1)[1].strip().rstrip(":") if key in first else None


def history(run_dir, depth=0):
    """A run's stats and detachment rows from step 0: those of the runs it
    started from (`--from`, followed back) before its own first step, then
    its own. A branch's first row is the state it started from, so its
    source's rows up to that step come first."""
    st = read_csv(os.path.join(run_dir, "stats.csv"))
    de = read_csv(os.path.join(run_dir, "detachment.csv"))
    src = fork_source(run_dir) if st else None
    if src and depth < 16 and os.path.isdir(src):
        s_st, s_de = history(src, depth + 1)
        k = st[0]["step"]
        st = [r for r in s_st if r["step"] < k] + st
        de = [e for e in s_de if e["step"] <= k] + de
    return st, de


def replicates(name, runs):
    """The stats and detachment rows of each replicate of a scene (from step 0,
    through the runs a branch started from)."""
    base = os.path.join(runs, name)
    dirs = sorted(d for d in (os.listdir(base) if os.path.isdir(base) else []) if d.startswith("rep-"))
    dirs = [os.path.join(base, d) for d in dirs] or [base]
    reps = []
    for d in dirs:
        st, de = history(d)
        if st:
            reps.append({"dir": d, "stats": st, "detach": de})
    return reps


def rep_label(name, runs, reps):
    """The replicates cell: the count, and whether the run had not finished
    when the report was written (its rows are then its state so far)."""
    if wall_of(name, runs):
        return str(len(reps))
    return "%d (unfinished: day %.1f)" % (len(reps), max(r["stats"][-1]["time"] for r in reps) / DAY)


def wall_of(name, runs):
    try:
        with open(os.path.join(runs, name, "wall.txt")) as f:
            w, n, j, rc = f.read().split()
            return float(w), int(n), int(j), int(rc)
    except (OSError, ValueError):
        return None


def mean_sd(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not xs:
        return None, None, 0
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return m, sd, len(xs)


def fmt(m, sd=None, n=None, digits=3):
    if m is None:
        return "-"
    s = "%.*g" % (digits, m)
    if sd is not None and n and n > 1:
        if abs(sd) <= 1e-12 * abs(m):
            sd = 0   # equal values: the sample sd is the round-off of their mean
        s += " ± %.*g" % (2, sd)
    return s


def fmt_ms(xs, digits=3, scale=1.0):
    m, sd, n = mean_sd([x * scale if x is not None else None for x in xs])
    return fmt(m, sd, n, digits)


def time_to_fraction(stats, frac):
    """Days at which the biofilm volume fraction first reaches frac (linear
    interpolation between steps), or None if never."""
    prev = None
    for r in stats:
        v = r["biofilm_volume_fraction"]
        if v >= frac:
            if prev is None:
                return r["time"] / DAY
            t0, v0 = prev["time"], prev["biofilm_volume_fraction"]
            return (t0 + (frac - v0) / (v - v0) * (r["time"] - t0)) / DAY
        prev = r
    return None


def at_time(stats, t):
    """The row closest to time t (s)."""
    return min(stats, key=lambda r: abs(r["time"] - t))


# ---- plotting -------------------------------------------------------------

HAVE_GNUPLOT = shutil.which("gnuplot") is not None


def gnuplot(png, script, data):
    """Writes each (name, rows) of data to a temporary file and runs script
    with @name@ replaced by its path. Returns the image's docs-relative path."""
    if not HAVE_GNUPLOT:
        return None
    tmp = os.path.join(IMG, ".data")
    os.makedirs(tmp, exist_ok=True)
    for key, rows in data.items():
        path = os.path.join(tmp, key + ".dat")
        with open(path, "w") as f:
            for row in rows:
                if row is None:
                    f.write("\n\n")        # a gnuplot data block break
                else:
                    f.write(" ".join("%.9g" % v if isinstance(v, float) else str(v) for v in row) + "\n")
        script = script.replace("@%s@" % key, path)
    head = ("set terminal pngcairo size 720,440 font 'sans,11'\nset output '%s'\n"
            "set grid lc rgb '#dddddd'\nset key top left reverse Left\n" % os.path.join(IMG, png))
    subprocess.run(["gnuplot"], input=(head + script).encode(), check=False)
    return "img/" + png


def copy_render(rep, view, dest):
    """Copies the last render (png/side_*.png or top_*.png) of a replicate."""
    pdir = os.path.join(rep["dir"], "png")
    pngs = sorted(p for p in os.listdir(pdir) if p.startswith(view + "_")) if os.path.isdir(pdir) else []
    if not pngs:
        return None
    shutil.copyfile(os.path.join(pdir, pngs[-1]), os.path.join(IMG, dest))
    return "img/" + dest


# ---- the sections ---------------------------------------------------------

class Report:
    def __init__(self):
        self.lines = []
        self.checks = []

    def w(self, s=""):
        self.lines.append(s)

    def check(self, what, ok, detail):
        mark = "holds" if ok else "does not hold"
        self.checks.append((what, ok))
        self.w("- %s: **%s** (%s)" % (what, mark, detail))

    def table(self, head, rows):
        if self.lines and self.lines[-1].startswith("- "):
            self.w()
        self.w("| " + " | ".join(head) + " |")
        self.w("|" + "---|" * len(head))
        for r in rows:
            self.w("| " + " | ".join(r) + " |")
        self.w()

    def image(self, path, alt):
        if self.lines and self.lines[-1].startswith("- "):
            self.w()
        if path:
            self.w("![%s](%s)" % (alt, path))
            self.w()


def nrep(reps):
    return "%d replicate%s" % (len(reps), "" if len(reps) == 1 else "s")


def sec_fig3(R, runs):
    reps = replicates("fig3", runs)
    R.w("## Fig. 3: three species, HET dominates")
    R.w()
    if not reps:
        R.w("Not run.")
        R.w()
        return
    st = reps[0]["stats"]
    groups = ["HET", "AOB", "NOB"]
    last = [r["stats"][-1] for r in reps]
    R.w("One HET, one AOB and one NOB cell at the centre of the substratum (scenes/fig3.ini, "
        "NUFEB's nitrifier kinetics), %s, %.1f days." % (nrep(reps), st[-1]["time"] / DAY))
    R.w()
    R.table(["group", "agents at the end", "biomass at the end (kg)", "share of active biomass"],
            [[g, fmt_ms([l["agents_" + g] for l in last]), fmt_ms([l["biomass_" + g] for l in last]),
              fmt_ms([l["biomass_" + g] / max(1e-300, sum(l["biomass_" + h] for h in groups)) for l in last])]
             for g in groups])
    share = [l["biomass_HET"] / max(1e-300, sum(l["biomass_" + h] for h in groups)) for l in last]
    R.check("HET dominates AOB and NOB", all(l["biomass_HET"] > l["biomass_AOB"] + l["biomass_NOB"] for l in last),
            "HET share of the active biomass at the end: %s" % fmt_ms(share))
    img = gnuplot("fig3_biomass.png",
                  "set logscale y\nset xlabel 'time (days)'\nset ylabel 'biomass (kg)'\n"
                  "plot '@d@' u 1:2 w l lw 2 lc rgb '#1f4fd8' t 'HET', '' u 1:3 w l lw 2 lc rgb '#d62728' t 'AOB', "
                  "'' u 1:4 w l lw 2 lc rgb '#2ca02c' t 'NOB'\n",
                  {"d": [(r["time"] / DAY, max(r["biomass_HET"], 1e-30), max(r["biomass_AOB"], 1e-30),
                          max(r["biomass_NOB"], 1e-30)) for r in st]})
    R.image(img, "Fig. 3 biomass per group over time")
    R.image(copy_render(reps[0], "side", "fig3_side.png"), "Fig. 3 side view")


def sec_fig4(R, runs):
    R.w("## Figs. 4-6: the delta-kappa sweep")
    R.w()
    R.w("40 HET cells, no flow, Table 1 (scenes/fig4_*.ini). The run stops at 15 % of the box "
        "volume or at 20 days. delta high = S_b x 4, kappa high = K_s x 4 (the sweep of the paper). "
        "Metrics at the end of the run; roughness is Eq. 8's sigma / mean height.")
    R.w()
    rows, res = [], {}
    for name, d, k in FIG4:
        reps = replicates(name, runs)
        if not reps:
            rows.append([d, k, "not run"] + ["-"] * 7)
            continue
        last = [r["stats"][-1] for r in reps]
        t15 = [time_to_fraction(r["stats"], 0.15) for r in reps]
        reached = [t for t in t15 if t is not None]
        res[(d, k)] = {"t15": reached, "reached": len(reached), "n": len(reps),
                       "rough": [l["roughness_rel"] for l in last], "por": [l["porosity"] for l in last],
                       "inert": [l["vf_inert"] for l in last], "eps": [l["vf_EPS"] for l in last],
                       "height": [l["max_height"] for l in last], "reps": reps,
                       "final_vf": [l["biofilm_volume_fraction"] for l in last],
                       "days": [l["time"] / DAY for l in last]}
        t15s = fmt_ms(reached) if len(reached) == len(reps) else (
            "%d of %d reached (%s); others at %s %% on day %s" % (
                len(reached), len(reps), fmt_ms(reached) if reached else "-",
                fmt_ms([l["biofilm_volume_fraction"] for l, t in zip(last, t15) if t is None], scale=100),
                fmt_ms([l["time"] / DAY for l, t in zip(last, t15) if t is None])))
        rows.append([d, k, rep_label(name, runs, reps), t15s, fmt_ms([l["max_height"] for l in last], scale=1e6),
                     fmt_ms([l["roughness_rel"] for l in last]), fmt_ms([l["porosity"] for l in last]),
                     fmt_ms([l["vf_bacteria"] for l in last]), fmt_ms([l["vf_EPS"] for l in last]),
                     fmt_ms([l["vf_inert"] for l in last])])
    R.table(["delta", "kappa", "replicates", "days to 15 %", "max height (um)", "roughness", "porosity",
             "bacteria vf", "EPS vf", "inert vf"], rows)
    if len(res) == 4:
        # all finished: compare at the end (15 % or day 20); otherwise at the
        # largest volume fraction that every run has reached, so that the
        # structures compared are the same size
        if all(wall_of(n, runs) for n, _, _ in FIG4):
            frac = 0.15
            m = {key: {q: mean_sd(v[q])[0] for q in ("rough", "por", "inert")} for key, v in res.items()}
        else:
            top = min(max(r["biofilm_volume_fraction"] for r in rep["stats"]) for v in res.values() for rep in v["reps"])
            frac = math.floor(top * 200) / 200.0
            m, rows2 = {}, []
            for name, d, k in FIG4:
                at = [next(r for r in rep["stats"] if r["biofilm_volume_fraction"] >= frac) for rep in res[(d, k)]["reps"]]
                m[(d, k)] = {"rough": mean_sd([r["roughness_rel"] for r in at])[0], "por": mean_sd([r["porosity"] for r in at])[0],
                             "inert": mean_sd([r["vf_inert"] for r in at])[0]}
                res[(d, k)]["t15"] = [time_to_fraction(rep["stats"], frac) for rep in res[(d, k)]["reps"]]
                res[(d, k)]["reached"] = res[(d, k)]["n"]
                rows2.append([d, k, fmt_ms(res[(d, k)]["t15"]), fmt_ms([r["mean_height"] for r in at], scale=1e6),
                              fmt_ms([r["roughness_rel"] for r in at]), fmt_ms([r["porosity"] for r in at]),
                              fmt_ms([r["vf_inert"] for r in at])])
            R.w("Not every run had finished, so the checks compare the four points at %.1f %% of the box, "
                "the largest volume that all of them had reached:" % (100 * frac))
            R.w()
            R.table(["delta", "kappa", "days to %.1f %%" % (100 * frac), "mean height (um)", "roughness", "porosity",
                     "inert vf"], rows2)
        pct = "%g %%" % (100 * frac)
        for k in ("low", "high"):
            R.check("smoother at higher delta (kappa %s)" % k, m[("high", k)]["rough"] < m[("low", k)]["rough"],
                    "roughness %.3g at delta high against %.3g at delta low" % (m[("high", k)]["rough"], m[("low", k)]["rough"]))
            R.check("more compact at higher delta (kappa %s)" % k, m[("high", k)]["por"] < m[("low", k)]["por"],
                    "porosity %.3g against %.3g" % (m[("high", k)]["por"], m[("low", k)]["por"]))
            R.check("inert fraction falls as delta rises (kappa %s)" % k, m[("high", k)]["inert"] < m[("low", k)]["inert"]
                    or m[("high", k)]["inert"] == 0,
                    "inert volume fraction %.3g against %.3g" % (m[("high", k)]["inert"], m[("low", k)]["inert"]))
        for d in ("low", "high"):
            R.check("smoother at higher kappa (delta %s)" % d, m[(d, "high")]["rough"] < m[(d, "low")]["rough"],
                    "roughness %.3g at kappa high against %.3g at kappa low" % (m[(d, "high")]["rough"], m[(d, "low")]["rough"]))
            R.check("more compact at higher kappa (delta %s)" % d, m[(d, "high")]["por"] < m[(d, "low")]["por"],
                    "porosity %.3g against %.3g" % (m[(d, "high")]["por"], m[(d, "low")]["por"]))
        # growth time: scenes that never reached 15 % count as slower than any that did
        def t_key(key):
            v = res[key]
            return mean_sd(v["t15"])[0] if v["reached"] == v["n"] else float("inf")
        for k in ("low", "high"):
            a, b = t_key(("high", k)), t_key(("low", k))
            R.check("growth time falls as delta rises (kappa %s)" % k, a < b,
                    "days to %s: %s at delta high, %s at delta low" % (pct, fmt(a) if a != float("inf") else "not reached",
                                                                       fmt(b) if b != float("inf") else "not reached"))
        for d in ("low", "high"):
            a, b = t_key((d, "high")), t_key((d, "low"))
            R.check("growth time falls as kappa rises (delta %s)" % d, a < b,
                    "days to %s: %s at kappa high, %s at kappa low" % (pct, fmt(a) if a != float("inf") else "not reached",
                                                                       fmt(b) if b != float("inf") else "not reached"))
        R.w()
        data, plot = {}, []
        colours = {"fig4_dlow_klow": "#1f4fd8", "fig4_dhigh_klow": "#d62728", "fig4_dlow_khigh": "#2ca02c",
                   "fig4_dhigh_khigh": "#9467bd"}
        for i, (name, d, k) in enumerate(FIG4):
            st = res[(d, k)]["reps"][0]["stats"]
            data["d%d" % i] = [(r["time"] / DAY, 100 * r["biofilm_volume_fraction"]) for r in st]
            plot.append("'@d%d@' u 1:2 w l lw 2 lc rgb '%s' t 'delta %s, kappa %s'" % (i, colours[name], d, k))
        img = gnuplot("fig4_growth.png", "set xlabel 'time (days)'\nset ylabel 'biofilm volume (% of the box)'\n"
                      "set arrow from graph 0, first 15 to graph 1, first 15 nohead dt 2 lc rgb '#888888'\n"
                      "plot " + ", ".join(plot) + "\n", data)
        R.image(img, "Figs. 4-6 biofilm volume over time")
        R.w("Renders at the end of each run (replicate 1; blue bacteria, grey EPS, cyan inert):")
        R.w()
        R.table(["", "kappa low", "kappa high"],
                [["delta %s" % d] + ["![](%s)" % (copy_render(res[(d, k)]["reps"][0], "side", "fig4_d%s_k%s_side.png" % (d, k))
                                                   or "") for k in ("low", "high")] for d in ("low", "high")])


def sec_fig7(R, runs):
    R.w("## Fig. 7: supply from the substratum")
    R.w()
    a, b = replicates("fig7", runs), replicates("fig4_dlow_klow", runs)
    if not a or not b:
        R.w("Not run.")
        R.w()
        return
    la, lb = [r["stats"][-1] for r in a], [r["stats"][-1] for r in b]
    R.table(["scene", "replicates", "days", "mean height (um)", "roughness", "porosity"],
            [["Fig. 7, from the substratum", str(len(a)), fmt_ms([l["time"] / DAY for l in la]),
              fmt_ms([l["mean_height"] for l in la], scale=1e6), fmt_ms([l["roughness_rel"] for l in la]),
              fmt_ms([l["porosity"] for l in la])],
             ["Fig. 4(b), from the bulk", str(len(b)), fmt_ms([l["time"] / DAY for l in lb]),
              fmt_ms([l["mean_height"] for l in lb], scale=1e6), fmt_ms([l["roughness_rel"] for l in lb]),
              fmt_ms([l["porosity"] for l in lb])]])
    ra, rb = mean_sd([l["roughness_rel"] for l in la])[0], mean_sd([l["roughness_rel"] for l in lb])[0]
    pa, pb = mean_sd([l["porosity"] for l in la])[0], mean_sd([l["porosity"] for l in lb])[0]
    R.check("flatter with supply from the substratum", ra < rb, "roughness %.3g against %.3g" % (ra, rb))
    R.check("more compact with supply from the substratum", pa < pb, "porosity %.3g against %.3g" % (pa, pb))
    R.w()
    R.table(["Fig. 7 (substratum supply)", "Fig. 4(b) (bulk supply)"],
            [["![](%s)" % (copy_render(a[0], "side", "fig7_side.png") or ""),
              "![](%s)" % (copy_render(b[0], "side", "fig4_dlow_klow_side.png") or "")]])


def sec_fig8(R, runs):
    R.w("## Figs. 8-9: growth under shear, T* = 140")
    R.w()
    R.w("Table 1 with a linear shear flow from the start, stopped at T* = t mu_m = 140 (t = 5.83 days).")
    R.w()
    rows, m = [], {}
    for name, g in FIG8:
        reps = replicates(name, runs)
        if not reps:
            rows.append([str(g), "not run", "-", "-", "-", "-"])
            continue
        last = [at_time(r["stats"], 140 / 2.7778e-4) for r in reps]
        m[g] = (mean_sd([l["roughness_rel"] for l in last])[0], mean_sd([l["porosity"] for l in last])[0], reps)
        rows.append([str(g), rep_label(name, runs, reps), fmt_ms([l["mean_height"] for l in last], scale=1e6),
                     fmt_ms([l["roughness_rel"] for l in last]), fmt_ms([l["porosity"] for l in last]),
                     fmt_ms([l["detach_events"] for l in last])])
    R.table(["shear_rate / mu_m", "replicates", "mean height (um)", "roughness", "porosity", "detachment events"], rows)
    if len(m) == 3 and not all(wall_of(n, runs) for n, _ in FIG8):
        R.w("(The trend checks wait for all three runs to finish.)")
        R.w()
    elif len(m) == 3:
        R.check("roughness falls with shear rate", m[0][0] > m[108][0] > m[144][0],
                "%.3g, %.3g, %.3g at 0, 108, 144" % (m[0][0], m[108][0], m[144][0]))
        R.check("porosity falls with shear rate", m[0][1] > m[108][1] > m[144][1],
                "%.3g, %.3g, %.3g at 0, 108, 144" % (m[0][1], m[108][1], m[144][1]))
        R.w()
        R.table(["0", "108", "144"], [["![](%s)" % (copy_render(m[g][2][0], "side", "fig8_%d_side.png" % g) or "")
                                      for g in (0, 108, 144)]])


def lognormal_fit(vols):
    """Maximum-likelihood lognormal (mean and sd of ln V) and the
    Kolmogorov-Smirnov distance of the sample from it, with the 5 %
    critical value 1.36 / sqrt(n) (parameters fitted from the same sample
    make the test conservative: a distance below it does not reject)."""
    logs = sorted(math.log(v) for v in vols if v > 0)
    n = len(logs)
    if n < 3:
        return None
    mu = sum(logs) / n
    s = math.sqrt(sum((x - mu) ** 2 for x in logs) / n)
    if s <= 0:
        return None
    cdf = lambda x: 0.5 * (1 + math.erf((x - mu) / (s * math.sqrt(2))))
    d = max(max((i + 1) / n - cdf(x), cdf(x) - i / n) for i, x in enumerate(logs))
    return mu, s, d, 1.36 / math.sqrt(n), n


def detach_summary(reps):
    """Per replicate: events, mean detached volume, rate (events per hour of
    shear), detached biomass as a fraction of the biomass when the shear
    began, and every event's volume and time since the shear began."""
    out = []
    for r in reps:
        st = r["stats"]
        on = [x for x in st if x.get("shear_rate", 0) > 0]
        if not on:
            out.append(None)
            continue
        t0 = st[max(0, st.index(on[0]) - 1)]["time"]
        m0 = st[max(0, st.index(on[0]) - 1)]["total_mass"]
        ev = [e for e in r["detach"] if e["time"] >= t0]
        hours = (on[-1]["time"] - t0) / 3600.0
        vols = [e["volume"] for e in ev]
        out.append({"events": len(ev), "mean_vol": sum(vols) / len(vols) if vols else 0.0,
                    "rate": len(ev) / hours if hours > 0 else 0.0, "vols": vols,
                    "frac": sum(e["biomass"] for e in ev) / m0 if m0 > 0 else 0.0,
                    "times": [(e["time"] - t0) / 3600.0 for e in ev], "hours": hours,
                    "height0": st[max(0, st.index(on[0]) - 1)]["max_height"]})
    return out


def spearman(pairs):
    """Spearman's rank correlation of (x, y) pairs: a monotone trend without
    assuming its form. Tied values share their mean rank; None when either
    variable is constant (no trend can be read)."""
    def ranks(v):
        order = sorted(range(len(v)), key=lambda i: v[i])
        r = [0.0] * len(v)
        k = 0
        while k < len(order):
            m = k
            while m + 1 < len(order) and v[order[m + 1]] == v[order[k]]:
                m += 1
            for q in range(k, m + 1):
                r[order[q]] = (k + m) / 2.0
            k = m + 1
        return r
    a, b = ranks([x for x, _ in pairs]), ranks([y for _, y in pairs])
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    sab = sum((p - ma) * (q - mb) for p, q in zip(a, b))
    saa = sum((p - ma) ** 2 for p in a)
    sbb = sum((q - mb) ** 2 for q in b)
    if saa == 0 or sbb == 0:
        return None
    return sab / math.sqrt(saa * sbb)


def trend_check(R, series, scenes, key, what, falling):
    """Check a monotone trend of a detachment metric over a series of scenes
    (at least three run)."""
    xs = [(series[n][0], mean_sd([d[key] for d in series[n][1]])[0]) for n, _ in scenes if n in series]
    if len(xs) < 3:
        return
    rho = spearman(xs)
    values = ", ".join("%g: %.3g" % p for p in xs)
    if rho is None:
        R.check(what, False, "the same value at every point, %s" % values)
    else:
        R.check(what, rho < 0 if falling else rho > 0, "Spearman rank correlation %.2f over %s" % (rho, values))


def series_points(runs, scenes, series, rows, columns):
    """The scenes (name, x) of a series that ran, as (name, x, detachment
    summaries, replicates), each also put in series[name]; a scene that did
    not run gets a "not run" row of the table's width in rows."""
    for name, x in scenes:
        reps = replicates(name, runs)
        ds = [d for d in detach_summary(reps) if d]
        if not ds:
            rows.append([str(x), "not run"] + ["-"] * (columns - 2))
            continue
        series[name] = (x, ds, reps)
        yield name, x, ds, reps


def detach_table(R, runs, label, scenes, series):
    """The detachment table of a series of scenes (name, x); each scene that
    ran goes into series[name] = (x, summaries, replicates)."""
    rows = []
    for name, x, ds, reps in series_points(runs, scenes, series, rows, 7):
        rows.append([str(x), rep_label(name, runs, reps), fmt_ms([d["height0"] for d in ds], scale=1e6),
                     fmt_ms([d["events"] for d in ds]), fmt_ms([d["rate"] for d in ds]),
                     fmt_ms([d["mean_vol"] for d in ds], scale=1e18), fmt_ms([d["frac"] for d in ds])])
    R.table([label, "replicates", "max height at shear start (um)", "events", "events per hour",
             "mean detached volume (um^3)", "detached / initial biomass"], rows)


def sec_fig10(R, runs):
    R.w("## Figs. 10-13: detachment under shear")
    R.w()
    R.w("4 HET cells grow without flow in the 200 um box; then a linear shear flow acts for one day "
        "and the x faces are open (scenes/fig10*.ini). Events are the runner's detachment events "
        "(a component losing its last link to the substratum); volumes include the EPS shells. "
        "Rate: events per hour of shear; detached biomass as a fraction of the biomass when the "
        "shear began.")
    R.w()
    series = {}
    detach_table(R, runs, "shear rate (1/s)", SHEARS, series)
    detach_table(R, runs, "height at shear start (um)", HEIGHTS, series)

    def trend(scenes, key, what, falling):
        trend_check(R, series, scenes, key, what, falling)

    trend(SHEARS, "mean_vol", "mean detached volume falls with shear rate", True)
    trend(HEIGHTS, "mean_vol", "mean detached volume falls with initial height", True)
    trend(SHEARS, "rate", "detachment rate rises with shear rate", False)
    trend(HEIGHTS, "rate", "detachment rate rises with initial height", False)
    R.w()
    ref = series.get("fig10_shear_0.20")
    if ref:
        x, ds, reps = ref
        hours = ds[0]["hours"]
        nb = 12
        counts = [0.0] * nb
        for d in ds:
            for t in d["times"]:
                counts[min(nb - 1, int(t / hours * nb))] += 1.0 / len(ds)
        peak = max(range(nb), key=lambda i: counts[i])
        R.w("Events over time at 0.2 1/s (mean over replicates, %d bins of %.1f h): %s." %
            (nb, hours / nb, ", ".join("%.1f" % c for c in counts)))
        R.w()
        R.check("detachment events rise, then fall", 0 < peak < nb - 1 and counts[peak] > counts[0] and counts[peak] > counts[-1],
                "the most events in bin %d of %d" % (peak + 1, nb) if sum(counts) > 0 else "no detachment event at all")
        img = None if sum(counts) == 0 else gnuplot("fig10_events.png", "set xlabel 'hours of shear'\nset ylabel 'events per bin'\nset style fill solid 0.6\n"
                      "set boxwidth %g\nplot '@d@' u 1:2 w boxes lc rgb '#1f4fd8' t 'detachment events, 0.2 1/s'\n" % (hours / nb * 0.9),
                      {"d": [((i + 0.5) * hours / nb, counts[i]) for i in range(nb)]})
        R.image(img, "detachment events over time")
        vols = [v for d in ds for v in d["vols"]]
        fit = lognormal_fit(vols)
        if fit:
            mu, s, dks, crit, n = fit
            R.w("Detached volumes at 0.2 1/s (%d events): lognormal fit by maximum likelihood, ln V = %.2f ± %.2f "
                "(V in m^3; median %.3g um^3). Kolmogorov-Smirnov distance %.3f against the 5 %% critical value %.3f."
                % (n, mu, s, math.exp(mu) * 1e18, dks, crit))
            R.w()
            R.check("detached volumes are lognormal", dks < crit, "KS distance %.3f, critical %.3f" % (dks, crit))
            R.w()
            logs = [math.log10(v * 1e18) for v in vols if v > 0]
            lo, hi = min(logs), max(logs)
            nbins = max(5, min(20, int(math.sqrt(len(logs)))))
            wdt = (hi - lo) / nbins if hi > lo else 1.0
            hist = [0] * nbins
            for v in logs:
                hist[min(nbins - 1, int((v - lo) / wdt))] += 1
            # the fitted density in log10 units, scaled to counts per bin
            curve = []
            for i in range(101):
                x = lo + (hi - lo) * i / 100.0
                z = (x * math.log(10) - (mu + math.log(1e18))) / s
                curve.append((x, len(logs) * wdt * math.log(10) * math.exp(-0.5 * z * z) / (s * math.sqrt(2 * math.pi))))
            img = gnuplot("fig10_volumes.png", "set xlabel 'log10 detached volume (um^3)'\nset ylabel 'events'\n"
                          "set style fill solid 0.5\nset boxwidth %g\n"
                          "plot '@h@' u 1:2 w boxes lc rgb '#7f7f7f' t 'events', '@c@' u 1:2 w l lw 2 lc rgb '#d62728' t 'lognormal fit'\n" % (wdt * 0.9),
                          {"h": [(lo + (i + 0.5) * wdt, float(hist[i])) for i in range(nbins)], "c": curve})
            R.image(img, "distribution of detached volumes")
        R.table(["before the shear", "after one day of shear"],
                [["![](%s)" % (render_at(reps[0], ds[0], "fig10_before.png") or ""),
                  "![](%s)" % (copy_render(reps[0], "side", "fig10_after.png") or "")]])


def dump_frames(path, after=-1):
    """Yields (step, {id: (x, y, z)}) for each frame of a LAMMPS text dump
    whose step is above after (the others are skipped unparsed)."""
    step, cur, mode = None, None, None
    with open(path) as f:
        for line in f:
            if line.startswith("ITEM:"):
                mode = line[6:].split()[0]
                if mode == "TIMESTEP" and cur is not None:
                    yield step, cur
                    cur = None
                continue
            if mode == "TIMESTEP":
                step = int(line)
                cur = {} if step > after else None
            elif mode == "ATOMS" and cur is not None:
                v = line.split()
                cur[int(v[0])] = (float(v[2]), float(v[3]), float(v[4]))
    if cur is not None:
        yield step, cur


def top_creep(rep, on_step, shear):
    """The top's creep late in the flow: the median downstream (x) speed, in
    um/s, of the agents whose centres lie 2-4 um below the highest centre,
    from the first dump after the flow's start to the final dump (1 s of
    flow per step), and that speed over the free flow's at the band's middle
    height (u = shear z; the runner's rest_height is 0 here). Both frames
    are under flow, so the growth before the flow does not enter. None
    without two such frames."""
    first = last = None
    try:
        for step, frame in dump_frames(os.path.join(rep["dir"], "agents.lammpstrj"), on_step):
            if first is None:
                first = (step, frame)
            else:
                last = (step, frame)
    except OSError:
        return None
    if first is None or last is None:
        return None
    (a, fa), (b, fb) = first, last
    top = max(p[2] for p in fa.values())
    dx = sorted(fb[i][0] - p[0] for i, p in fa.items() if top - 4e-6 <= p[2] < top - 2e-6 and i in fb)
    if not dx:
        return None
    m = dx[len(dx) // 2] if len(dx) % 2 else 0.5 * (dx[len(dx) // 2 - 1] + dx[len(dx) // 2])
    speed = m / (b - a)
    return 1e6 * speed, speed / (shear * (top - 3e-6))


def sec_fig10_capped(R, runs):
    R.w("### Figs. 10-13 with NUFEB's integration (capped steps)")
    R.w()
    R.w("NUFEB's inputs integrate the mechanics in steps of 10 s with each displacement cut to "
        "10 nm (`timestep 10`, `fix nve/limit 1e-8`). The same under the flow here: `[flow] "
        "mechanics_time = 1000`, `capped_dt = 10` (capped_disp 1e-8 m; ibm_dem.h od_fixed_step), "
        "100 steps per biological step for the day of flow, from the 4.6-day film of the shear "
        "series above (fig10_grown), with the held bed of `anchor_height` standing in for NUFEB's "
        "substratum friction. Not a convergent scheme; run to see whether NUFEB's integration "
        "is what makes the paper's films erode.")
    R.w()
    detach_table(R, runs, "shear rate (1/s)", CAPPED, {})
    reps = replicates("fig10c_shear_1", runs)
    if reps and copy_render(reps[0], "side", "fig10c_shear_1_after.png"):
        R.w("*The 4.6-day film after a day of flow at 1 1/s by capped steps:*")
        R.w()
        R.w("![the 4.6-day film after a day of flow at 1 1/s by capped steps](img/fig10c_shear_1_after.png)")
        R.w()


def sec_fig10_seconds(R, runs):
    R.w("### Figs. 10-13 with seconds of flow (implicit steps)")
    R.w()
    R.w("The scenes above relax the film by explicit overdamped steps, which the contacts limit to "
        "about 1e-4 s: each biological step lets the flow act for milliseconds. Here each "
        "biological step gets 1 s of flow, in backward-Euler steps of 0.5 s (`[flow] "
        "mechanics_time = 1`, `implicit_dt = 0.5`; ibm_dem.h, IMPLICIT STEPS), for 10 biological "
        "steps (`duration = 10000`): 10 s of flow, not the paper's day, which is out of reach at "
        "about 35 s of CPU per second of flow on the 18 um film. The shear series uses the 18 um "
        "film (scenes/fig10_height_18.ini with --set flow.shear_rate), and goes past the paper's "
        "largest rate, 0.24 1/s, to 0.3-2 1/s to find where the film yields. Carried out: the "
        "biomass that left through the open x faces (the ledger's `left`), as a fraction of the "
        "biomass when the shear began. Top's creep: the median downstream speed, from the first dump "
        "after the flow's start to the last, of the agents whose centres lie 2-4 um below the "
        "highest centre, and that speed as a fraction of the free flow's at the band's middle height.")
    R.w()
    by_shear, by_height, seconds_of_flow = {}, {}, {}
    # one scene (0.2 1/s on the 18 um film) is a point of both series
    for label, scenes, series in (("shear rate (1/s), 18 um film", SECONDS_SHEARS, by_shear),
                                  ("height at shear start (um), 0.2 1/s", SECONDS_HEIGHTS, by_height)):
        rows = []
        for name, x, ds, reps in series_points(runs, scenes, series, rows, 10):
            carried, flow_s, cpu, shift, share = [], [], [], [], []
            for r in reps:
                st = r["stats"]
                on = [i for i, row in enumerate(st) if row.get("shear_rate", 0) > 0]
                if not on:
                    continue
                # the flow starts at the end of the first row that reports it and
                # acts mechanics_time = 1 s in each later row; the wall timers are
                # cumulative
                before = st[on[0]]
                seconds = len(on) - 1
                carried.append((st[-1]["left"] - before["left"]) / before["total_mass"])
                flow_s.append(seconds)
                if seconds > 0:
                    cpu.append((st[on[-1]]["wall_mechanics"] - before["wall_mechanics"]) / seconds)
                creep = top_creep(r, int(before["step"]), before["shear_rate"])
                if creep is not None:
                    shift.append(creep[0])
                    share.append(creep[1])
            seconds_of_flow[name] = flow_s[0] if flow_s else 0
            rows.append([str(x), rep_label(name, runs, reps), fmt_ms([d["height0"] for d in ds], scale=1e6),
                         fmt_ms(flow_s), fmt_ms([d["events"] for d in ds]),
                         fmt_ms([d["frac"] for d in ds]), fmt_ms(carried),
                         fmt_ms(shift, digits=2) if shift else "-", fmt_ms(share, digits=2) if share else "-",
                         fmt_ms(cpu, digits=2)])
        R.table([label, "replicates", "max height at shear start (um)", "s of flow", "events",
                 "detached / initial biomass", "carried out / initial biomass",
                 "top's creep late in the flow (um/s)", "creep / free flow", "mechanics wall s per s of flow"], rows)
    paper = [(n, x) for n, x in SECONDS_SHEARS if x <= 0.24]
    trend_check(R, by_shear, paper, "events", "with seconds of flow, detachment events rise with shear rate (0.04-0.24 1/s)", False)
    trend_check(R, by_height, SECONDS_HEIGHTS, "events", "with seconds of flow, detachment events rise with initial height", False)
    R.w()
    pics = []
    for name, x in SECONDS_SHEARS:
        if name in by_shear and x in (0.2, 1, 2):
            img = copy_render(by_shear[name][2][0], "side", "fig10s_shear_%g_after.png" % x)
            if img:
                pics.append(("the 18 um film after %d s of flow at %g 1/s" % (seconds_of_flow[name], x), img))
    for name, x in SECONDS_HEIGHTS:
        if name in by_height and x != 18:
            img = copy_render(by_height[name][2][0], "side", "fig10s_height_%g_after.png" % x)
            if img:
                pics.append(("the %g um film after %d s of flow at 0.2 1/s" % (x, seconds_of_flow[name]), img))
    for caption, img in pics:
        R.w("*%s:*" % caption.capitalize())
        R.w()
        R.image(img, caption)


def render_at(rep, d, dest):
    """The last side render written before the shear began."""
    pdir = os.path.join(rep["dir"], "png")
    if not os.path.isdir(pdir):
        return None
    st = rep["stats"]
    on = [x for x in st if x.get("shear_rate", 0) > 0]
    if not on:
        return None
    step0 = int(on[0]["step"])
    pngs = sorted(p for p in os.listdir(pdir) if p.startswith("side_") and int(p[5:-4]) < step0)
    if not pngs:
        return None
    shutil.copyfile(os.path.join(pdir, pngs[-1]), os.path.join(IMG, dest))
    return "img/" + dest


def machine():
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return "%s, %d cores visible, %s %s" % (cpu, os.cpu_count() or 0, platform.system(), platform.release())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--replicates", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default="", help="comma-separated scene names (default: all)")
    ap.add_argument("--runs", default=os.path.join(ROOT, "out", "reproduce"))
    ap.add_argument("--reuse", action="store_true", help="keep runs that finished before")
    ap.add_argument("--report-only", action="store_true", help="run nothing; report what is in --runs")
    ap.add_argument("--doc", default=os.path.join(DOCS, "reproduction.md"))
    ap.add_argument("--ibm", default=IBM, help="the runner to use (default build/ibm)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="passed to every run (for a quick look: --set run.stop_time=20000)")
    args = ap.parse_args()
    if not args.report_only and not os.access(args.ibm, os.X_OK):
        sys.exit("reproduce: %s is missing; run `make` first" % args.ibm)
    only = set(s for s in args.only.split(",") if s)
    for name, scene, sets, _ in SCENES:
        if not only or name in only:
            run_scene(name, scene, sets, args)
    os.makedirs(IMG, exist_ok=True)
    R = Report()
    R.w("# Reproducing the paper")
    R.w()
    R.w("Generated by `make reproduce` (tools/reproduce.py) from the runs in %s; do not edit by hand. "
        "Jayathilake et al., \"A mechanistic Individual-based Model of microbial communities\", "
        "PLOS ONE 2017; scenes and parameters: scenes/*.ini (every key: docs/scenes.md). Values are the mean "
        "± the sample standard deviation over the replicates." % os.path.relpath(args.runs, ROOT))
    R.w()
    if not HAVE_GNUPLOT:
        R.w("(gnuplot was not found: the plots are missing; `apt-get install gnuplot-nox` and rerun with --report-only.)")
        R.w()
    sec_fig3(R, args.runs)
    sec_fig4(R, args.runs)
    sec_fig7(R, args.runs)
    sec_fig8(R, args.runs)
    sec_fig10(R, args.runs)
    sec_fig10_seconds(R, args.runs)
    sec_fig10_capped(R, args.runs)
    R.w("## Summary of the checks")
    R.w()
    held = sum(1 for _, ok in R.checks if ok)
    R.w("%d of %d trend checks hold." % (held, len(R.checks)))
    R.w()
    notes = os.path.join(DOCS, "reproduction-notes.md")
    if os.path.exists(notes):
        R.w("## Where the results differ from the paper, and why")
        R.w()
        with open(notes) as f:
            R.w(f.read().strip())
        R.w()
    R.w("## Wall times")
    R.w()
    R.w("Machine: %s. `build/ibm` as built by `make` (-O2). Replicates ran in parallel processes (`--jobs`), "
        "on a machine shared with other work, so the times are an upper bound." % machine())
    R.w()
    rows = []
    for name, scene, _, fig in SCENES:
        w = wall_of(name, args.runs)
        reps = replicates(name, args.runs)
        if w:
            rows.append([name, fig, str(w[1]), str(w[2]), "%.0f" % w[0], "%.1f" % (reps[0]["stats"][-1]["time"] / DAY) if reps else "-",
                         "ok" if w[3] == 0 else "exit %d" % w[3]])
    R.table(["scene", "figure", "replicates", "jobs", "wall time (s)", "simulated days", "status"], rows)
    with open(args.doc, "w") as f:
        f.write("\n".join(R.lines) + "\n")
    shutil.rmtree(os.path.join(IMG, ".data"), ignore_errors=True)
    print("reproduce: wrote %s (%d of %d checks hold)" % (os.path.relpath(args.doc, ROOT), held, len(R.checks)))


if __name__ == "__main__":
    main()
