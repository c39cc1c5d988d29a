"""The tables of benchmarks/README.md, generated from the results files in benchmarks/results/.

    python benchmarks/report.py           # rewrite every <!-- table:NAME --> ... <!-- /table:NAME --> block
    python benchmarks/report.py --check   # exit 1, naming each table that differs from a regeneration

Every number is recomputed from the files as the benchmark scripts compute it: a run's score is
the mean of its last 3 evaluations (minicrl.stats.final_score), a comparison the probability of
improvement with its 95% bootstrap interval (minicrl.stats.probability_of_improvement). Where no
JSON holds a result, a table reads the `name: value` lines (or the fixed phrases) of a txt file
in the same folder, and fails loudly if they are gone. Only numpy, json and minicrl/stats.py
(loaded from its file, so that jax is never imported): it runs in a fraction of a second.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import pathlib
import re
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "benchmarks" / "README.md"


def _load_stats():
    """minicrl/stats.py by its path: `import minicrl.stats` would import the package, and jax."""
    spec = importlib.util.spec_from_file_location("_minicrl_stats", ROOT / "minicrl" / "stats.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


stats = _load_stats()

# The paper's numbers, printed beside ours and labelled so (one file, which lesson 06 reads too).
PAPER_SMAX = json.loads((RESULTS / "paper_smax.json").read_text())["win_rate"]
MAPS = tuple(PAPER_SMAX)
ALGO_NAMES = {"icrl": "ICRL", "ippo": "IPPO", "mappo": "MAPPO"}


# ---------------------------------------------------------------------------------------------
# Reading the files
# ---------------------------------------------------------------------------------------------
CACHE = {}


def load(name):
    """A results file, relative to benchmarks/results/: parsed JSON, or the text of a txt file."""
    if name not in CACHE:
        path = RESULTS / name
        CACHE[name] = json.loads(path.read_text()) if name.endswith(".json") else path.read_text()
    return CACHE[name]


def lines(name):
    """The `name: value` lines of a txt results file (comments and other lines skipped)."""
    out = {}
    for line in load(name).splitlines():
        if line.startswith("#") or ": " not in line:
            continue
        key, value = line.split(": ", 1)
        out[key.strip()] = value.strip()
    return out


def phrase(name, pattern):
    """The groups of a fixed phrase of a txt file (whitespace and comment marks ignored), or an
    error naming it."""
    text = " ".join(" ".join(line.lstrip("#") for line in load(name).splitlines()).split())
    match = re.search(pattern, text)
    if match is None:
        raise ValueError(f"benchmarks/results/{name} no longer holds the phrase {pattern!r}")
    return match.groups()


def parse_stem(stem):
    """'smax_3s_vs_5z_icrl_nobits' -> ('smax', '3s_vs_5z', 'icrl', 'nobits'), as benchmarks/smax.py names runs."""
    engine, rest = stem.split("_", 1)
    map_name = next(m for m in MAPS if rest.startswith(m + "_"))
    algo, _, variant = rest[len(map_name) + 1:].partition("_")
    return engine, map_name, algo, variant


def scores(runs):
    """(runs,) each run's final win rate: the mean of its last 3 evaluations."""
    return np.array([stats.final_score(r["win_rate"]) for r in runs])


def first_wins(runs):
    return np.array([math.inf if r["first_train_win"] is None else r["first_train_win"] for r in runs], float)


# ---------------------------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------------------------
def table(header, rows):
    """A markdown table; numbers are formatted by the caller."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def f2(x):
    return f"{x:.2f}"


def per_seed(values, fmt=f2):
    return " / ".join(fmt(v) for v in values)


def steps(n):
    """Env steps: 2915200 -> '2.92M', 97600 -> '98k', inf -> 'never'."""
    if not np.isfinite(n):
        return "never"
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def median_first_win(runs):
    """The median env steps to the first training win; 'never' where most runs never won."""
    return steps(float(np.median(first_wins(runs))))


def won(runs):
    return f"{int(np.isfinite(first_wins(runs)).sum())} of {len(runs)}"


def span(values):
    """'0.57 to 0.87', or one number where all are equal."""
    lo, hi = f2(min(values)), f2(max(values))
    return lo if lo == hi else f"{lo} to {hi}"


def rate(x):
    """A learning rate or coefficient as the presets write it: 0.0003 -> '3e-4', 0.01 -> '0.01'."""
    return f"{x:.0e}".replace("e-0", "e-") if 0 < x < 1e-3 + 1e-12 else f"{x:g}"


def interval(p, lo, hi):
    return f"{p:.2f} [{lo:.2f}, {hi:.2f}]"


def improvement(x, y):
    return interval(*stats.probability_of_improvement(np.asarray(x, float), np.asarray(y, float)))


def minutes(seconds):
    return f"{seconds / 60:g} min"


def source(*names):
    return "Source: " + ", ".join(f"`benchmarks/results/{n}`" for n in names) + "."


# ---------------------------------------------------------------------------------------------
# Tag (benchmarks/tag.py -> tag.json)
# ---------------------------------------------------------------------------------------------
TAG_POLICIES = {"random": "random play", "greedy": "greedy chaser (scripted)",
                "icrl": "ICRL, team goal (the paper's m_g)", "icrl_each": "ICRL, one goal per predator",
                "ippo": "IPPO, sparse reward"}
TAG_MAPS = {"tag3": "`tag:3`", "tag6": "`tag:6`"}


def tag_table():
    bench = load("tag.json")
    seeds = sorted({r["seed"] for rs in bench["variants"]["tag3"].values() for r in rs})
    rows = []
    for v, runs in bench["variants"].items():
        for policy, label in TAG_POLICIES.items():
            rs = runs.get(policy)
            if not rs:
                continue
            tags = [r["tags_per_episode"] for r in rs]
            trained = [r["curve"]["env_steps"][-1] for r in rs if r["curve"]]
            rows.append((TAG_MAPS[v], label, per_seed(tags, lambda x: f"{x:.1f}"), f"{np.median(tags):.1f}",
                         per_seed([r["episodes_with_tag"] for r in rs]),
                         per_seed([r["steps_with_tag"] for r in rs], lambda x: f"{x:.1f}"),
                         f"{np.median([r['return'] for r in rs]):.0f}",
                         per_seed(trained, steps) if trained else "scripted"))
    seed_names = ", ".join(map(str, seeds))
    header = ("map", "policy", f"tags per episode, seeds {seed_names}", "median",
              "episodes with a tag, per seed", "contact steps per episode, per seed", "team return (median)",
              "env steps trained, per seed")
    note = (f"Training budget {minutes(bench['budget_s'])} per learner and seed, seeds {seed_names} "
            f"(scripted policies: the same evaluation keys); {bench['episodes']} evaluation episodes "
            "of the deterministic policy per seed. " + source("tag.json"))
    return table(header, rows) + "\n\n" + note


def tag_improvement_table():
    bench = load("tag.json")
    rows = []
    for v, runs in bench["variants"].items():
        ippo = [r["tags_per_episode"] for r in runs["ippo"]]
        for mine in ("icrl", "icrl_each"):
            if mine in runs:
                x = [r["tags_per_episode"] for r in runs[mine]]
                rows.append((TAG_MAPS[v], TAG_POLICIES[mine], f"{len(x)} against {len(ippo)}", improvement(x, ippo)))
    header = ("map", "ICRL's goal map", "seeds", "P(ICRL > IPPO), tags per episode [95% bootstrap]")
    return table(header, rows) + "\n\n" + source("tag.json")


# ---------------------------------------------------------------------------------------------
# SMAX-lite (benchmarks/smax.py -> smax.json, smax_cause.json, smax_runs/, txt reports)
# ---------------------------------------------------------------------------------------------
def engine_name(engine):
    return "SMAX-lite" if engine == "smax" else "JaxMARL"


def smax_rows(results, stems, paper=True):
    rows = []
    for stem in stems:
        entry = results[stem]
        engine, map_name, algo, variant = parse_stem(stem)
        runs = entry["runs"]
        finals = scores(runs)
        best = np.median([max(r["win_rate"]) for r in runs])
        row = [f"`{map_name}`", engine_name(engine), ALGO_NAMES[algo], f"`{stem}`", minutes(entry["budget_s"]),
               ", ".join(str(r["seed"]) for r in runs), per_seed(finals), f2(np.median(finals)), f2(best),
               won(runs), median_first_win(runs), steps(np.median([r["env_steps"][-1] for r in runs]))]
        if paper:
            row.append(f2(PAPER_SMAX[map_name][algo]) if not variant and engine == "smax" else "")
        rows.append(row)
    return rows


SMAX_HEADER = ("map", "engine", "method", "stem", "budget", "seeds", "final win rate, per seed",
               "median", "best evaluation (median)", "seeds with a training win",
               "first training win (median env steps)", "env steps at the end (median)")


def smax_table():
    results = load("smax.json")
    stems = ["smax_3m_icrl", "smax_3m_ippo", "smax_3m_mappo", "jaxmarl_3m_icrl",
             "smax_2s3z_icrl", "smax_2s3z_ippo", "smax_2s3z_mappo"]
    rows = smax_rows(results, stems)
    return (table(SMAX_HEADER + ("the paper (best, 50M steps)",), rows) + "\n\n"
            "Final win rate: the mean of a run's last 3 evaluations, each 256 greedy battles. "
            "Best evaluation: a run's highest evaluation, nearer the paper's statistic (the best point of "
            "training, mean over its seeds). "
            + source("smax.json"))


def smax_improvement_table():
    results = load("smax.json")
    rows = []
    for map_name in ("3m", "2s3z"):
        for theirs in ("ippo", "mappo"):
            a, b = f"smax_{map_name}_icrl", f"smax_{map_name}_{theirs}"
            rows.append((f"`{map_name}`", f"`{a}` > `{b}`", f"{len(results[a]['runs'])} against {len(results[b]['runs'])}",
                         improvement(scores(results[a]["runs"]), scores(results[b]["runs"]))))
    table_a = table(("map", "comparison", "seeds", "P(improvement) [95% bootstrap]"), rows)
    # each JaxMARL stem against its SMAX-lite twin at the smaller final step count of both
    gaps = []
    for stem in results:
        twin = "smax" + stem[len("jaxmarl"):]
        if stem.startswith("jaxmarl_") and twin in results:
            at, gap = equal_steps_gap(results[stem]["runs"], results[twin]["runs"])
            gaps.append((f"`{stem}` against `{twin}`", steps(at), f"{gap:+.2f}"))
    table_b = table(("engines", "equal env steps", "median win rate, JaxMARL minus SMAX-lite"), gaps)
    return table_a + "\n\n" + table_b + "\n\n" + source("smax.json")


def equal_steps_gap(runs, twin_runs):
    """benchmarks/smax.py's equal_steps_gap: both stems' curves at the smaller final step
    count S of all their runs -> (S, median win rate at S of runs minus that of twin_runs)."""
    at = min(r["env_steps"][-1] for r in [*runs, *twin_runs])
    med = lambda rs: np.median([np.interp(at, r["env_steps"], r["win_rate"]) for r in rs])
    return at, float(med(runs) - med(twin_runs))


# --- the cause study ------------------------------------------------------------------------
CAUSE_ORDER = ("", "nobits", "endbattle", "nobits_endbattle")


def cause_table():
    cause = load("smax_cause.json")
    rows = []
    for engine in ("smax", "jaxmarl"):
        for variant in CAUSE_ORDER:
            stem = "_".join(filter(None, (engine, "3m_ippo", variant)))
            runs = cause[stem]["runs"]
            finals = scores(runs)
            shipped = (engine, variant) in (("smax", ""), ("jaxmarl", "nobits_endbattle"))
            rows.append((engine_name(engine) + (" (as shipped)" if shipped else ""),
                         "no" if "nobits" in variant else "yes",
                         "at the battle" if "endbattle" in variant else "one step after",
                         f"`{stem}`", per_seed(finals), f2(np.median(finals)), won(runs),
                         steps(np.median([r["env_steps"][-1] for r in runs]))))
    seeds = ", ".join(str(r["seed"]) for r in cause["smax_3m_ippo"]["runs"])
    budget = minutes(cause["smax_3m_ippo"]["budget_s"])
    header = ("engine", "known-dead bits", "episode ends", "stem", f"final win rate, seeds {seeds}",
              "median", "seeds with a training win", "env steps at the end (median)")
    return (table(header, rows) + "\n\n" + f"IPPO on `3m`, {budget} per run, seeds {seeds}. "
            + source("smax_cause.json"))


def cause_engines_table():
    cause = load("smax_cause.json")
    rows = []
    for engine in ("smax", "jaxmarl", None):
        runs = [r for stem, e in cause.items() if engine is None or parse_stem(stem)[0] == engine for r in e["runs"]]
        first = first_wins(runs)
        hit = np.isfinite(first)
        finals = scores(runs)
        rows.append(("both engines" if engine is None else engine_name(engine), len(runs), int(hit.sum()),
                     f"{steps(first[hit].min())} / {steps(np.median(first[hit]))} / {steps(first[hit].max())}",
                     span(finals[hit]), span(finals[~hit])))
    header = ("engine", "runs", "runs with a training win", "first training win (min / median / max env steps)",
              "final win rate of those runs", "final win rate of the others")
    return table(header, rows) + "\n\n" + source("smax_cause.json")


def cause_diagnostics_table():
    d = lines("smax_cause_diagnostics.txt")
    names = {"random": "uniform over the valid actions", "attack_or_stop": "attack or stop, uniformly",
             "east": "attack the first enemy in range, else move east",
             "stop": "attack the first enemy in range, else stop"}
    rows = [(f"`{p}`: {text}",
             d[f"smax_3m_{p}_win_rate"], d[f"smax_3m_{p}_episode_length"],
             d[f"jaxmarl_3m_{p}_win_rate"], d[f"jaxmarl_3m_{p}_episode_length"]) for p, text in names.items()]
    first = lambda e: "/".join(d[f"{e}_3m_ippo_first_update_episode_length_p{q}"] for q in (10, 50, 90))
    rows.append(("IPPO's stochastic policy after one update (JaxMARL's observation and ending on both; "
                 "lengths: 10th/50th/90th percentile)",
                 d["smax_3m_ippo_first_update_win_rate"], first("smax"),
                 d["jaxmarl_3m_ippo_first_update_win_rate"], first("jaxmarl")))
    header = ("ally policy on `3m`", "SMAX-lite win rate", "SMAX-lite episode length",
              "JaxMARL win rate", "JaxMARL episode length")
    return (table(header, rows) + "\n\n" + "First episode of each of 1,024 environments per policy, "
            f"JaxMARL {d['jaxmarl_version']}. " + source("smax_cause_diagnostics.txt"))


# --- tuning ---------------------------------------------------------------------------------
TUNING = {"base": "none (the preset: target_entropy 0.5, updates_per_epoch 40, lr 1e-3, hidden (256, 256))",
          "B": "updates_per_epoch 80", "C": "lr 5e-4", "D": "hidden (512, 512)"}
TUNING_TXT = "smax_tuning_3m.txt"


def tuning_records(name):
    folder = RESULTS / "smax_runs" / "tuning_3m" / name
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*_seed*.json"))]


def tuning_runs(name):
    return [record["run"] for record in tuning_records(name)]


def lag(runs, last=10):
    """Greedy evaluation minus the training battles' (stochastic) win rate, over the last
    `last` evaluations, mean over runs: how far the data-collecting policy trails the greedy one."""
    return float(np.mean([np.nanmean(np.subtract(r["win_rate"][-last:], r["train_win_rate"][-last:])) for r in runs]))


def stopped_a():
    """Variant A of smax_tuning_3m.txt, which has no run file: (steps, seconds, its last-10 mean, base's)."""
    return phrase(TUNING_TXT, r"A seed 0 stopped at (\S+) steps \((\d+) s\), \S+ behind: its last 10 "
                              r"evaluations averaged (\S+), base's (\S+) at the same epoch")


def target_a():
    """The target entropy that variant A of smax_tuning_3m.txt tried."""
    return phrase(TUNING_TXT, r"A target_entropy (\S+) B updates_per_epoch")[0]


def tuning_table():
    rows = []
    for name, change in TUNING.items():
        runs = tuning_runs(name)
        finals = scores(runs)
        rows.append((name, change, ", ".join(str(r["seed"]) for r in runs), per_seed(finals), f2(finals.mean()),
                     median_first_win(runs), steps(np.median([r["env_steps"][-1] for r in runs])),
                     f"{lag(runs):+.2f}", f"`smax_runs/tuning_3m/{name}/`"))
        if name == "base":
            at, seconds, mine, base = stopped_a()
            rows.append(("A", f"target_entropy {target_a()}", "0", f"stopped at {at} env steps ({seconds} s): "
                         f"its last 10 evaluations {mine}, base's {base} at the same epoch", "", "", "", "",
                         f"`{TUNING_TXT}` (no run file)"))
    budget = tuning_records("base")[0]["budget_s"]
    header = ("variant", "change", "seeds", "final win rate, per seed", "mean", "first training win (median)",
              "env steps at the end (median)", "greedy minus training win rate (last 10 evaluations)", "source")
    return (table(header, rows) + "\n\n" + f"ICRL on `3m`, {minutes(budget)} per run, tuning seeds only. "
            "Source: `benchmarks/results/smax_runs/tuning_3m/`, "
            f"`benchmarks/results/{TUNING_TXT}`.")


def target_entropy_table():
    te, default, lag_before, one, best, budget, before = phrase(
        "settings_history.txt",
        r"target_entropy (\S+) nats \(the default is 0\.5 ln 8 = (\S+)\): with it the stochastic training "
        r"win rate no longer lags the deterministic one by (\S+), and one seed on one core ended at (\S+) "
        r"\(best (\S+)\) after (\d+) min, against (\S+) before")
    base = tuning_runs("base")
    _, seconds, mine, base_then = stopped_a()
    rows = [(f"{default} (`icrl.Config`'s default, 0.5 ln 8)", "one tuning seed", "not stated",
             f"final {before}", f"{lag_before} (training behind greedy)", "`settings_history.txt`"),
            (f"{te} (the preset)", "one tuning seed", f"{budget} min", f"final {one} (best {best})",
             "no longer", "`settings_history.txt`"),
            (f"{te} (the preset)", ", ".join(str(r["seed"]) for r in base), minutes(tuning_records("base")[0]["budget_s"]),
             f"final {per_seed(scores(base))}", f"{lag(base):+.2f}", "`smax_runs/tuning_3m/base/`"),
            (target_a(), "0", f"stopped at {seconds} s", f"last 10 evaluations {mine} (base {base_then} at the same epoch)",
             "", f"`{TUNING_TXT}`")]
    header = ("target entropy (nats)", "seeds", "budget", "win rate", "greedy minus training win rate", "source")
    return (table(header, rows) + "\n\n" + "ICRL on `3m`, the preset otherwise. The first two rows are the figures "
            "`settings_history.txt` reports; no run file holds them. "
            "Source: `benchmarks/results/settings_history.txt`, `benchmarks/results/smax_runs/tuning_3m/base/`, "
            f"`benchmarks/results/{TUNING_TXT}`.")


def tuning_seeds_table():
    bench = load("smax_tuning.json")
    rows = []
    for map_name, entry in bench.items():
        for algo, runs in entry["curves"].items():
            for r in runs:
                evals = np.asarray(r["win_rate"], float)
                firsts = np.asarray(r["env_steps"])[evals > 0]
                rows.append((f"`{map_name}`", ALGO_NAMES[algo], r["seed"], minutes(entry["budget_s"]),
                             f2(stats.final_score(evals)), f2(evals.max()),
                             steps(firsts[0]) if len(firsts) else "never", steps(r["env_steps"][-1])))
    header = ("map", "method", "seed", "budget", "final win rate", "best evaluation",
              "first evaluation with a win (env steps)", "env steps at the end")
    return (table(header, rows) + "\n\n" + "The file holds the curves only (no settings, no training win "
            "rates). " + source("smax_tuning.json"))


def sweep_table():
    d = lines("smax_sweep_2s3z.txt")
    rows = []
    records = [json.loads(p.read_text()) for p in (RESULTS / "smax_runs" / "sweep").glob("*.json")]
    records.sort(key=lambda r: (r["stem"], r["config"]["ent_coef"], r["config"]["lr"], r["config"]["seed"]))
    for record in records:
        c, run, algo = record["config"], record["run"], parse_stem(record["stem"])[2]
        chosen = d[f"{record['stem']}_sweep_best"] == f"ent_coef {c['ent_coef']} lr {c['lr']}"
        rows.append((ALGO_NAMES[algo], rate(c["ent_coef"]), rate(c["lr"]), c["seed"],
                     minutes(record["budget_s"]), f2(stats.final_score(run["win_rate"])), f2(max(run["win_rate"])),
                     "never" if run["first_train_win"] is None else steps(run["first_train_win"]),
                     steps(run["env_steps"][-1]), "chosen" if chosen else ""))
    header = ("method", "ent_coef", "lr", "seed", "budget", "final win rate", "best evaluation",
              "first training win", "env steps", "the sweep's choice")
    return (table(header, rows) + "\n\n" + "Source: `benchmarks/results/smax_runs/sweep/`, the choice "
            "from `benchmarks/results/smax_sweep_2s3z.txt`.")


# --- harder maps, and the bits ----------------------------------------------------------------
def harder_table():
    results = load("smax.json")
    rows = []
    for map_name in ("8m", "3s_vs_5z", "6h_vs_8z"):
        for algo in ("icrl", "ippo"):
            stem = f"smax_{map_name}_{algo}"
            entry = results[stem]
            for r in entry["runs"]:
                last = r["win_rate"][-10:]
                rows.append((f"`{map_name}`", ALGO_NAMES[algo], r["seed"], minutes(entry["budget_s"]),
                             f2(stats.final_score(r["win_rate"])), f2(max(r["win_rate"])),
                             span(last),
                             "never" if r["first_train_win"] is None else steps(r["first_train_win"]),
                             steps(r["env_steps"][-1]), f2(PAPER_SMAX[map_name][algo])))
    header = ("map", "method", "seed", "budget", "final win rate", "best evaluation", "last 10 evaluations",
              "first training win", "env steps", "the paper (best, 50M steps)")
    return table(header, rows) + "\n\n" + source("smax.json")


NOBITS = ("smax_3m_icrl", "smax_3m_icrl_nobits", "smax_2s3z_icrl", "smax_2s3z_icrl_nobits",
          "smax_2s3z_ippo", "smax_2s3z_ippo_nobits")


def nobits_table():
    results = load("smax.json")
    rows = []
    for stem, row in zip(NOBITS, smax_rows(results, NOBITS, paper=False)):
        variant = parse_stem(stem)[3]
        algo = parse_stem(stem)[2]
        sees = "no (m_g still reads them)" if variant and algo == "icrl" else "no" if variant else "yes"
        rows.append(row[:1] + row[2:4] + [sees] + row[4:8] + row[9:])
    header = ("map", "method", "stem", "networks see the bits", "budget", "seeds", "final win rate, per seed",
              "median", "seeds with a training win", "first training win (median)", "env steps at the end (median)")
    return table(header, rows) + "\n\n" + source("smax.json")


def nobits_improvement_table():
    results = load("smax.json")
    pairs = [("smax_3m_icrl", "smax_3m_icrl_nobits", "the bits, for ICRL's networks"),
             ("smax_2s3z_icrl", "smax_2s3z_icrl_nobits", "the bits, for ICRL's networks"),
             ("smax_3m_icrl_nobits", "smax_3m_ippo", "ICRL without, IPPO with the bits"),
             ("smax_2s3z_icrl_nobits", "smax_2s3z_ippo", "ICRL without, IPPO with the bits"),
             ("smax_2s3z_icrl_nobits", "smax_2s3z_ippo_nobits", "neither network sees them")]
    rows = [(f"`{a}` > `{b}`", what, f"{len(results[a]['runs'])} against {len(results[b]['runs'])}",
             improvement(scores(results[a]["runs"]), scores(results[b]["runs"]))) for a, b, what in pairs]
    return table(("comparison", "what differs", "seeds", "P(improvement) [95% bootstrap]"), rows) + "\n\n" + source("smax.json")


# ---------------------------------------------------------------------------------------------
# Ablations (benchmarks/ablations.py -> ablations.json)
# ---------------------------------------------------------------------------------------------
ABLATION_DEFAULTS = {"goal": "health", "unit_types": "all", "relabel": "geometric", "learner": "icrl"}


def ablation_table(study):
    bench = load("ablations.json")
    default = ABLATION_DEFAULTS[study]
    rows = []
    for env_label, record in bench["studies"][study].items():
        smax = env_label not in ("switches", "maze")
        config = bench["configs"]["smax" if smax else "grid"]
        epochs = record["smax_epochs" if smax else "grid_epochs"]
        budget = f"{epochs} ({steps(epochs * config['num_envs'] * config['unroll_length'])} env steps)"
        finals = {v: np.asarray(x["final"]) for v, x in record["variants"].items()}
        for variant, final in finals.items():
            p = ""
            if variant != default:
                p = stats.probability_of_improvement(finals[default], final)
                stored = record["prob_improvement"][variant]
                if not np.allclose(p, stored):
                    raise ValueError(f"ablations.json: {study}/{env_label}/{variant}: P {stored} on file, {p} recomputed")
                p = interval(*p)
            rows.append((f"`{env_label}`", budget, record["seeds"], f"`{variant}`" + (" (default)" if variant == default else ""),
                         per_seed(final), f"{final.mean():.2f} ± {final.std():.2f}", p, record["status"].split(" (")[0]))
    header = ("env", "epochs (env steps)", "seeds", "variant", "final score, per seed", "mean ± sd",
              f"P({default} > variant) [95% bootstrap]", "status")
    commands = sorted({r["command"] for r in bench["studies"][study].values()})
    status = "; ".join(f"`{env}`: {r['status']}" for env, r in bench["studies"][study].items())
    return (table(header, rows) + "\n\n" + f"Status: {status}. Made by "
            + "; ".join(f"`{c}`" for c in commands) + ". " + source("ablations.json"))


def unit_actions_table():
    record = load("ablations.json")["studies"]["unit_types"]["2s3z"]
    rows = []
    for variant, v in record["variants"].items():
        shares = v["action_shares"]                                    # one {type: {...}} per seed
        for unit in shares[0]:
            rows.append((f"`{variant}`", unit, *(per_seed([s[unit][a] for s in shares]) for a in ("move", "stop", "attack"))))
    header = ("variant", "unit type", "moves, per seed", "stops, per seed", "attacks, per seed")
    return (table(header, rows) + "\n\n" + "Shares of the living allies' steps under the deterministic "
            "policy, one episode limit of steps from reset. " + source("ablations.json"))


# ---------------------------------------------------------------------------------------------
# The grid baselines (benchmarks/baselines.py -> baselines.txt)
# ---------------------------------------------------------------------------------------------
def baselines_table():
    d = lines("baselines.txt")
    rows = []
    for env in ("maze", "switches"):
        for algo in ("icrl", "ippo", "mappo"):
            seeds = sorted({int(m.group(1)) for k in d for m in [re.match(rf"{env}_{algo}_seed(\d+)_", k)] if m})
            get = lambda name: [float(d[f"{env}_{algo}_seed{s}_{name}"]) for s in seeds]
            rows.append((f"`grid:{env}`", ALGO_NAMES[algo], f"{float(d[f'{env}_budget_seconds']):.0f} s",
                         ", ".join(map(str, seeds)), per_seed(get("final_success")),
                         f2(float(d[f"{env}_{algo}_final_success_median"])),
                         per_seed(get("time_to_90"), lambda x: f"{x:.0f}"),
                         per_seed(get("steps_to_90"), steps), steps(np.median(get("env_steps")))))
    header = ("env", "method", "budget", "seeds", "final success, per seed", "median",
              "seconds to 90%, per seed", "env steps to 90%, per seed", "env steps at the end (median)")
    return (table(header, rows) + "\n\n" + "Final success: a fresh deterministic evaluation over 256 "
            "environments at the end of the budget. " + source("baselines.txt"))


# ---------------------------------------------------------------------------------------------
TABLES = {
    "tag": tag_table, "tag-improvement": tag_improvement_table,
    "smax": smax_table, "smax-improvement": smax_improvement_table,
    "smax-cause": cause_table, "smax-cause-engines": cause_engines_table,
    "smax-cause-diagnostics": cause_diagnostics_table,
    "smax-tuning": tuning_table, "smax-target-entropy": target_entropy_table,
    "smax-tuning-seeds": tuning_seeds_table, "smax-sweep": sweep_table,
    "smax-harder": harder_table, "smax-nobits": nobits_table, "smax-nobits-improvement": nobits_improvement_table,
    "ablation-goal": lambda: ablation_table("goal"), "ablation-unit-types": lambda: ablation_table("unit_types"),
    "ablation-unit-actions": unit_actions_table, "ablation-relabel": lambda: ablation_table("relabel"),
    "ablation-learner": lambda: ablation_table("learner"), "baselines": baselines_table,
}
BLOCK = re.compile(r"<!-- table:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /table:(?P=name) -->", re.S)


def generate():
    """{name: markdown} for every table."""
    return {name: make() for name, make in TABLES.items()}


def blocks(text):
    """{name: body} of every table block in a README's text (the body without its last newline)."""
    return {m.group("name"): m.group("body").removesuffix("\n") for m in BLOCK.finditer(text)}


def rewrite(text, tables):
    """The README's text with every block's body replaced by its table; an unknown block is an error."""
    unknown = set(blocks(text)) - set(tables)
    if unknown:
        raise ValueError(f"benchmarks/README.md has blocks that report.py does not make: {sorted(unknown)}")
    return BLOCK.sub(lambda m: f"<!-- table:{m['name']} -->\n{tables[m['name']]}\n<!-- /table:{m['name']} -->", text)


def differing(text, tables):
    """The names of the tables whose block in `text` is missing or differs from `tables`."""
    found = blocks(text)
    return [name for name in tables if found.get(name) != tables[name]]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the README differs from a regeneration")
    args = parser.parse_args()
    text, tables = README.read_text(), generate()
    if args.check:
        bad = differing(text, tables)
        if bad:
            print(f"benchmarks/README.md differs from a regeneration in: {', '.join(bad)} "
                  "(run python benchmarks/report.py)", file=sys.stderr)
            sys.exit(1)
        print(f"benchmarks/README.md: all {len(tables)} tables match the results files")
        return
    README.write_text(rewrite(text, tables))
    missing = [name for name in tables if name not in blocks(text)]
    print(f"rewrote {len(tables) - len(missing)} tables in benchmarks/README.md"
          + (f"; no block for: {', '.join(missing)}" if missing else ""))


if __name__ == "__main__":
    main()
