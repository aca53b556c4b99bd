"""Sweeps on Ray Tune: ``python -m ar3n_gym.sweep SPEC.toml [--out DIR]``.

Each point of a ``train`` sweep is one training run of the Rust trainer (``ar3n_gym.train``,
the interpreter released while it trains) inside a Ray worker; Ray schedules them, a fixed
number of CPUs per point, and ASHA stops the poor ones early from their validation margins.
Each point of a ``cohort`` sweep is one virtual cohort (``ar3n_gym.cohort``: a study run
offline and analysed), judged by the between-arm difference and its power. Ray is started on
this machine unless ``RAY_ADDRESS`` names a cluster (docs/sweeps.md).

The spec (TOML)::

    kind = "train"
    [base]                      # what every point shares
    params_file = "p.toml"      # `ar3n train --params` (relative to the spec); optional
    config_file = "c.toml"      # `ar3n --config`; optional
    steps = 20000
    shapes = "train"
    eval_episodes = 20
    [space]                     # the axes: `seed`, `steps`, `eval_episodes`, `params.KEY`,
                                # `config.SECTION.KEY`
    seed = { grid = [1, 2] }
    "params.gamma" = { grid = [0.95, 0.99] }
    "config.reward.delta" = { loguniform = [0.1, 10.0] }    # or uniform, randint, choice
    [budget]
    samples = 1                 # draws of the random axes per grid point
    random_seed = 0             # the random axes' draws
    cpus_per_point = 1
    max_concurrent = 2          # 0: as many as the CPUs allow
    time_budget_s = 3600        # optional
    [early_stopping]
    asha = true
    grace_validations = 2       # validations a point always gets
    reduction_factor = 2
    [best]
    keep = 3                    # the best points re-evaluated on the report stream
    episodes = 200

A cohort sweep (no early stopping, no [best]: every point is a figure to read)::

    kind = "cohort"
    [base]
    config_file = "learn-slack.toml"    # the patients' model (`ar3n --config`)
    policy_file = "../../policies/ar3n-default.onnx"   # for a `policy` arm
    arms = "policy,er"          # first − second is the objective
    protocol = "paper"          # or paper-short, or a protocol file (relative to the spec)
    subjects = 20               # per arm; power needs 10 or more
    seed = 1                    # the study's: its patients
    sample_every = 20
    [space]                     # `seed`, `subjects`, `sample_every`, `config.SECTION.KEY`
    "config.patient.learning.slow_rate" = { grid = [0.002, 0.004, 0.008] }
    subjects = { grid = [10, 40] }

Written in DIR as the points finish: ``points.jsonl`` and ``points.csv`` (a row per point:
its values, status, objective and figures, or its error), for a training sweep
``points/ID/policy.onnx`` with its ``card.json``; at the end, for a training sweep,
``best/N-ID/`` (policy, card, ``report.json``: the paired evaluation on the report stream);
``objective.png`` (the objective over each axis) and ``sweep.json``. The sweep never replaces the shipped policy: a person does
(docs/policies.md).
"""

import argparse
import csv
import json
import os
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from . import work

OBJECTIVE = "margin_over_er"
TOP_KEYS = {"kind", "base", "space", "budget", "early_stopping", "best"}
BASE_KEYS = {"params_file", "config_file", "steps", "shapes", "eval_episodes"}
# A cohort point's objective: the first arm's mean T1→T3 change − the second's (points;
# negative: the first arm's patients reduced their error more).
COHORT_OBJECTIVE = "difference_pct"
COHORT_BASE_KEYS = {"config_file", "policy_file", "arms", "protocol", "subjects", "seed",
                    "sample_every", "before", "after"}
COHORT_POINT_KEYS = ("seed", "subjects", "sample_every")
COHORT_FIGURES = ("difference_pct", "ci95_low", "ci95_high", "test", "p", "p_holm", "hedges_g",
                  "power_at_n", "power_n", "n80", "n80_normal", "paired_difference_pct",
                  "paired_ci95_low", "paired_ci95_high", "paired_p", "first_change_pct",
                  "second_change_pct", "sessions", "wall_s")
BUDGET_KEYS = {"samples", "cpus_per_point", "max_concurrent", "time_budget_s", "random_seed"}
ASHA_KEYS = {"asha", "grace_validations", "reduction_factor"}
BEST_KEYS = {"keep", "episodes"}
DISTRIBUTIONS = {"grid", "choice", "uniform", "loguniform", "randint"}
POINT_KEYS = ("seed", "steps", "eval_episodes")


class SpecError(ValueError):
    """The spec cannot be run; the message names the key and what to do."""


def _unknown(table, allowed, where):
    extra = sorted(set(table) - allowed)
    if extra:
        raise SpecError(f"{where}: unknown key `{extra[0]}` (known: {', '.join(sorted(allowed))})")


def _number(v, what):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"{what}: {v!r} is not a number")
    return v


def load_spec(path):
    """The spec at ``path``, checked: every key known, every axis well formed, and every
    axis's values accepted by the Rust parsers (an unknown trainer or model key, or a value of
    the wrong type, is refused here, before Ray starts)."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except OSError as e:
        raise SpecError(f"cannot read the spec {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not TOML: {e}") from None
    _unknown(spec, TOP_KEYS, str(path))
    kind = spec.get("kind", "train")
    if kind not in ("train", "cohort"):
        raise SpecError(f"{path}: kind = {kind!r}: a sweep is \"train\" or \"cohort\"")
    cohort = kind == "cohort"
    point_keys = COHORT_POINT_KEYS if cohort else POINT_KEYS
    prefixes = ("config.",) if cohort else ("params.", "config.")
    base = dict(spec.get("base", {}))
    _unknown(base, COHORT_BASE_KEYS if cohort else BASE_KEYS, "[base]")
    files = ["params_file", "config_file", "policy_file"]
    if cohort and "protocol" in base and base["protocol"] not in ("paper", "paper-short"):
        files.append("protocol")  # a protocol file, relative to the spec as the others
    for f in files:
        if f in base:
            p = (path.parent / base[f]).resolve()
            if not p.is_file():
                raise SpecError(f"[base] {f} = {base[f]!r}: no such file ({p})")
            base[f] = str(p)
    if cohort:
        for k in ("early_stopping", "best"):
            if k in spec:
                raise SpecError(f"[{k}]: a cohort sweep has none (a point is one cohort of "
                                "seconds, and every point is a figure to read); remove it")
        for k in ("subjects", "seed", "sample_every"):
            if k in base and (isinstance(base[k], bool) or not isinstance(base[k], int)
                              or base[k] < 1):
                raise SpecError(f"[base] {k} = {base[k]!r}: give a positive integer")
        try:
            base["given_arms"] = work.check_cohort(**_cohort_check_args(base, {}))
        except ValueError as e:
            raise SpecError(f"[base]: {e}") from None
    budget = dict(spec.get("budget", {}))
    _unknown(budget, BUDGET_KEYS, "[budget]")
    asha = dict(spec.get("early_stopping", {}))
    _unknown(asha, ASHA_KEYS, "[early_stopping]")
    best = dict(spec.get("best", {}))
    _unknown(best, BEST_KEYS, "[best]")
    space = spec.get("space", {})
    if not space:
        raise SpecError(f"{path}: [space] has no axis: give at least one, e.g. "
                        "seed = { grid = [1, 2] }")
    axes = {}
    for key, axis in space.items():
        if key not in point_keys and not key.startswith(prefixes):
            others = ("`config.SECTION.KEY` (`ar3n config`)" if cohort else
                      "`params.KEY` (`ar3n train --print-params`) or `config.SECTION.KEY` "
                      "(`ar3n config`)")
            raise SpecError(f"[space] `{key}`: an axis of a {kind} sweep is one of "
                            f"{', '.join(point_keys)}, {others}")
        if not isinstance(axis, dict) or len(axis) != 1 or next(iter(axis)) not in DISTRIBUTIONS:
            raise SpecError(f"[space] `{key}`: give one of {', '.join(sorted(DISTRIBUTIONS))}, "
                            f"e.g. {{ grid = [1, 2] }}; got {axis!r}")
        (how, values), = axis.items()
        if not isinstance(values, list) or not values:
            raise SpecError(f"[space] `{key}`: {how} needs a non-empty list, got {values!r}")
        if how in ("uniform", "loguniform", "randint"):
            if len(values) != 2:
                raise SpecError(f"[space] `{key}`: {how} needs [low, high], got {values!r}")
            lo, hi = (_number(v, f"[space] `{key}`") for v in values)
            if not lo < hi or (how == "loguniform" and lo <= 0):
                raise SpecError(f"[space] `{key}`: {how} needs 0 < low < high for loguniform, "
                                f"low < high otherwise; got {values!r}")
            if how == "randint" and not all(isinstance(v, int) for v in values):
                raise SpecError(f"[space] `{key}`: randint needs integers, got {values!r}")
        axes[key] = (how, values)
    # The Rust parsers see every value of a grid or choice and both ends of a range.
    for key, (how, values) in axes.items():
        for v in values:
            probe = {key: (int(v) if how == "randint" else v)}
            try:
                if cohort:
                    _cohort_inputs(base, probe, check_only=True)
                else:
                    _point_inputs(base, probe, check_only=True)
            except (ValueError, TypeError) as e:
                raise SpecError(f"[space] `{key}` = {v!r}: {e}") from None
    return {
        "path": str(path),
        "kind": kind,
        "base": base,
        "axes": axes,
        "budget": {"samples": 1, "cpus_per_point": 1, "max_concurrent": 0, "random_seed": 0,
                   **budget},
        "asha": {"asha": True, "grace_validations": 2, "reduction_factor": 2, **asha},
        "best": {"keep": 3, "episodes": 200, **best},
    }


def _point_inputs(base, point, check_only=False):
    """The train() arguments of one point: the base with the point's values on top."""
    params, config = {}, {}
    args = {k: base[k] for k in ("params_file", "config_file", "shapes", "eval_episodes")
            if k in base}
    args["steps"] = base.get("steps")
    args["seed"] = 1
    for key, v in point.items():
        if key in POINT_KEYS:
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError(f"{key} takes an integer, not {v!r}")
            args[key] = v
        elif key.startswith("params."):
            params[key[len("params."):]] = v
        else:
            config[key[len("config."):]] = v
    args["params"] = params or None
    args["config"] = config or None
    if check_only:
        work.check(**{k: args.get(k) for k in ("params_file", "params", "config_file", "config")},
                   steps=args["steps"], shapes=args.get("shapes", "train"))
    return args


def _cohort_check_args(base, config):
    return {"arms": base.get("arms", "policy,er"), "protocol": base.get("protocol", "paper"),
            "config_file": base.get("config_file"), "config": config or None,
            "policy_file": base.get("policy_file"), "before": base.get("before", "T1"),
            "after": base.get("after", "T3")}


def _cohort_inputs(base, point, check_only=False):
    """The cohort() arguments of one point: the base with the point's values on top."""
    args = {k: base[k] for k in ("subjects", "seed", "sample_every") if k in base}
    args.setdefault("subjects", 20)
    config = {}
    for key, v in point.items():
        if key in COHORT_POINT_KEYS:
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TypeError(f"{key} takes a positive integer, not {v!r}")
            args[key] = v
        else:
            config[key[len("config."):]] = v
    checked = _cohort_check_args(base, config)
    if check_only:
        work.check_cohort(**checked)
    return {**checked, **args}


def _param_space(axes, tune):
    def dist(how, values):
        if how == "grid":
            return tune.grid_search(values)
        if how == "choice":
            return tune.choice(values)
        if how == "uniform":
            return tune.uniform(*values)
        if how == "loguniform":
            return tune.loguniform(*values)
        return tune.randint(values[0], values[1] + 1)  # inclusive, as the spec reads
    return {key: dist(how, values) for key, (how, values) in axes.items()}


def _trainable(base):
    """The function each Ray worker runs for a point: trains, reporting every validation
    (ASHA's rungs), then the final figures with the policy as a checkpoint."""

    def point(values):
        from ray import tune

        args = _point_inputs(base, values)
        steps = work.check(params_file=args.get("params_file"), params=args["params"],
                           steps=args["steps"])["steps"]
        last = {}

        def on_validation(v):
            last.update(v)
            if v["step"] >= steps:
                return True  # the final report below carries it, with the policy
            tune.report({"step": v["step"], OBJECTIVE: v["margin_over_er"],
                         "margin_low": v["margin_low"], "mean_reward": v["mean_reward"]})
            return True

        started = time.monotonic()
        policy, card = work.train(**args, on_validation=on_validation)
        wall = time.monotonic() - started
        figures = _card_figures(card)
        objective = figures["validation_margin_over_er"]
        if args["config"]:
            # A point that changes the model (the reward's weights, say) is judged by the base
            # model's reward on the validation patients: its card's figures are in its own.
            std = work.evaluate(policy, config_file=base.get("config_file"),
                                shapes=base.get("shapes", "train"), stream="validation",
                                episodes=max(3, int(args.get("eval_episodes", 20))),
                                resamples=2000)
            er = work.paired(std, "er")
            figures["base_reward_margin_over_er"] = er["mean_difference"]
            figures["base_reward_margin_over_er_low"] = er["ci"]["low"]
            objective = er["mean_difference"]
        with tempfile.TemporaryDirectory() as d:
            Path(d, "policy.onnx").write_bytes(policy)
            Path(d, "card.json").write_text(json.dumps(card, indent=1))
            exported = [v for v in card["validation"] if v["step"] == card["exported_step"]]
            final = {"step": steps, "final": True, "wall_s": wall,
                     OBJECTIVE: objective,
                     "margin_low": figures.get("base_reward_margin_over_er_low",
                                               figures["validation_margin_over_er_low"]),
                     "mean_reward": exported[0]["mean_reward"] if exported else None,
                     **figures}
            tune.report(final, checkpoint=tune.Checkpoint.from_directory(d))

    return point


def _cohort_trainable(base, cpus):
    """The function each Ray worker runs for a cohort point: the cohort on the point's
    ``cpus`` threads, into a database in a temporary directory, reported once with its
    figures."""

    def point(values):
        from ray import tune

        args = _cohort_inputs(base, values)
        result = work.cohort(**args, threads=max(1, int(cpus)))
        first, second = base["given_arms"][:2]
        b = work.between(result, first, second)
        means = {r["arm"]: r["mean_change_pct"] for r in result["analysis"]["arms"]}
        shown = {a: f"{l} ({a})" for l, a in result["arms"].items()}
        figures = {
            "difference_pct": b["difference_pct"],
            "ci95_low": (b["ci95_pct"] or [None, None])[0],
            "ci95_high": (b["ci95_pct"] or [None, None])[1],
            "test": b["test"], "p": b["p"], "p_holm": b["p_holm"], "hedges_g": b["hedges_g"],
            "power_at_n": b["power_at_n"], "power_n": b["power_n"], "n80": b["n80"],
            "n80_normal": b["n80_normal"],
            "paired_difference_pct": b["paired_difference_pct"],
            "paired_ci95_low": (b["paired_ci95_pct"] or [None, None])[0],
            "paired_ci95_high": (b["paired_ci95_pct"] or [None, None])[1],
            "paired_p": b["paired_p"],
            "first_change_pct": means.get(shown[first]),
            "second_change_pct": means.get(shown[second]),
            "sessions": result["sessions"], "wall_s": result["wall_s"],
        }
        tune.report({"final": True, **figures})

    return point


def _card_figures(card):
    """The exported policy's paired figures from its card's final evaluation: the first set
    is the training shapes on validation patients, the second the held-out shapes on report
    patients."""
    out = {"exported_step": card["exported_step"], "train_wall_s": card["wall_time_s"],
           "steps_per_s": card["steps_per_s"]}
    for name, s in zip(("validation", "report"), card["final_evaluation"]):
        schedules = [c for c in s["paired_reward"] if c["baseline"].startswith("schedule:")]
        pairs = [("er", work.paired(s, "er"))] + [("schedule", c) for c in schedules[:1]]
        for label, c in pairs:
            out[f"{name}_margin_over_{label}"] = c["mean_difference"]
            out[f"{name}_margin_over_{label}_low"] = c["ci"]["low"]
    return out


class _Writer:
    """Writes each point's row as it ends (Ray Tune callback): nothing that finished is lost
    if the sweep is stopped."""

    def __init__(self, out, axes, figures):
        self.out = Path(out)
        self.axes = list(axes)
        self.figures = figures
        self.rows = {}
        self.retried = set()
        (self.out / "points").mkdir(parents=True, exist_ok=True)

    def row(self, trial, status, error=None):
        r = trial.last_result or {}
        row = {"id": trial.trial_id, "status": status,
               **{k: trial.config.get(k) for k in self.axes},
               "retried": trial.trial_id in self.retried}
        for k in self.figures:
            row[k] = r.get(k)
        row["error"] = error
        self.rows[trial.trial_id] = row
        with open(self.out / "points.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        self._csv()
        return row

    def _csv(self):
        rows = list(self.rows.values())
        keys = list(rows[0])
        tmp = self.out / ".points.csv.partial"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.out / "points.csv")

    def callback(self):
        from ray.tune import Callback

        writer = self

        class Cb(Callback):
            def on_trial_recover(self, iteration, trials, trial, **info):
                writer.retried.add(trial.trial_id)

            def on_trial_complete(self, iteration, trials, trial, **info):
                r = trial.last_result or {}
                status = "done" if r.get("final") else "stopped"
                writer.row(trial, status)
                if status == "done" and trial.checkpoint is not None:
                    dest = writer.out / "points" / trial.trial_id
                    shutil.copytree(trial.checkpoint.path, dest, dirs_exist_ok=True)

            def on_trial_error(self, iteration, trials, trial, **info):
                writer.row(trial, "failed", _error_of(trial))

        return Cb()


# A training point's figures, in its row.
TRAIN_FIGURES = ("step", OBJECTIVE, "margin_low", "mean_reward", "wall_s", "exported_step",
                 "train_wall_s", "steps_per_s", "validation_margin_over_er",
                 "validation_margin_over_er_low", "validation_margin_over_schedule",
                 "report_margin_over_er", "report_margin_over_er_low",
                 "report_margin_over_schedule", "base_reward_margin_over_er",
                 "base_reward_margin_over_er_low")


def _error_of(trial):
    text = getattr(trial, "error_msg", None)
    path = getattr(trial, "error_file", None)
    if not text and path and os.path.exists(path):
        text = Path(path).read_text()
    lines = [l for l in (text or "unknown error").strip().splitlines() if l.strip()]
    return lines[-1] if lines else "unknown error"


def run(spec, out):
    """Runs the sweep of a loaded spec into ``out``; returns the summary (also written as
    ``sweep.json``)."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search import BasicVariantGenerator

    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    address = os.environ.get("RAY_ADDRESS")
    ray.init(address=address, include_dashboard=False, log_to_driver=False,
             ignore_reinit_error=True)
    startup_s = time.monotonic() - t0
    cpus = int(ray.cluster_resources().get("CPU", 1))
    b, a = spec["budget"], spec["asha"]
    cohort = spec["kind"] == "cohort"
    scheduler = None
    if cohort:
        trainable = _cohort_trainable(spec["base"], b["cpus_per_point"])
        metric, mode = COHORT_OBJECTIVE, "min"
        writer = _Writer(out, spec["axes"], COHORT_FIGURES)
    else:
        trainable, metric, mode = _trainable(spec["base"]), OBJECTIVE, "max"
        writer = _Writer(out, spec["axes"], TRAIN_FIGURES)
        steps = spec["base"].get("steps") or work.check(
            params_file=spec["base"].get("params_file"))["steps"]
        if a["asha"]:
            scheduler = ASHAScheduler(time_attr="step", max_t=max(int(steps), 1),
                                      grace_period=_grace(spec, a),
                                      reduction_factor=a["reduction_factor"])
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": b["cpus_per_point"]}),
        param_space=_param_space(spec["axes"], tune),
        tune_config=tune.TuneConfig(
            metric=metric, mode=mode, scheduler=scheduler, num_samples=b["samples"],
            # The generator's own limit: TuneConfig's max_concurrent_trials did not hold with a
            # search algorithm given (Ray 2.61: two points ran at once with a limit of one).
            search_alg=BasicVariantGenerator(random_state=b["random_seed"],
                                             max_concurrent=b["max_concurrent"]),
            time_budget_s=b.get("time_budget_s")),
        run_config=tune.RunConfig(
            name="sweep", storage_path=str(out / "ray"), callbacks=[writer.callback()],
            failure_config=tune.FailureConfig(max_failures=1), verbose=1),
    )
    started = time.monotonic()
    tuner.fit()
    sweep_s = time.monotonic() - started
    rows = list(writer.rows.values())
    best = [] if cohort else _best(spec, out, rows)
    summary = {
        "spec": spec["path"], "kind": spec["kind"], "ray_address": address or "local",
        "cpus": cpus, "ray_startup_s": startup_s, "sweep_s": sweep_s, "points": len(rows),
        "done": sum(r["status"] == "done" for r in rows),
        "stopped": sum(r["status"] == "stopped" for r in rows),
        "failed": sum(r["status"] == "failed" for r in rows),
    }
    if cohort:
        first, second = spec["base"]["given_arms"][:2]
        summary["objective"] = f"{first} − {second}: mean {spec['base'].get('before', 'T1')}→" \
                               f"{spec['base'].get('after', 'T3')} change, percentage points"
        summary["resolved"] = sum(1 for r in rows if r.get("ci95_low") is not None
                                  and (r["ci95_low"] > 0 or r["ci95_high"] < 0))
        summary["paired_resolved"] = sum(
            1 for r in rows if r.get("paired_ci95_low") is not None
            and (r["paired_ci95_low"] > 0 or r["paired_ci95_high"] < 0))
        _plot_cohort(out, spec["axes"], rows, summary["objective"])
    else:
        summary["best"] = best
        summary["note"] = "the shipped policy is replaced by a person, never by the sweep"
        _plot(out, spec["axes"], rows)
    (out / "sweep.json").write_text(json.dumps(summary, indent=1))
    ray.shutdown()
    return summary


def _best(spec, out, rows):
    """The best training points, re-evaluated on the report stream (held-out shapes and
    patients the validation never saw) before they are offered."""
    done = [r for r in rows if r["status"] == "done" and r[OBJECTIVE] is not None]
    done.sort(key=lambda r: r[OBJECTIVE], reverse=True)
    best = []
    for rank, r in enumerate(done[: spec["best"]["keep"]], 1):
        src = out / "points" / r["id"]
        dest = out / "best" / f"{rank}-{r['id']}"
        shutil.copytree(src, dest, dirs_exist_ok=True)
        # Re-evaluated on the report stream before it is offered (held-out shapes and
        # patients the validation never saw).
        report = work.evaluate((src / "policy.onnx").read_bytes(),
                               config_file=spec["base"].get("config_file"),
                               shapes="test", stream="report",
                               episodes=spec["best"]["episodes"])
        (dest / "report.json").write_text(json.dumps(report, indent=1))
        er = work.paired(report, "er")
        best.append({"rank": rank, "id": r["id"], OBJECTIVE: r[OBJECTIVE],
                     "report_over_er": er["mean_difference"],
                     "report_over_er_ci": [er["ci"]["low"], er["ci"]["high"]],
                     "dir": str(dest.relative_to(out))})
    return best


def _grace(spec, a):
    """ASHA's grace period in steps: the given number of validations (at the base's
    validation interval)."""
    base = spec["base"]
    every = work.check(params_file=base.get("params_file"), steps=base.get("steps"))[
        "validate_every"]
    return max(1, int(a["grace_validations"] * every))


def _plot(out, axes, rows):
    """The objective against each axis: a panel per axis, done points as dots, points
    stopped early as crosses."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(axes)
    fig, panels = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(panels[0], keys):
        for status, marker, label in (("done", "o", "trained to the end"),
                                      ("stopped", "x", "stopped early (ASHA)")):
            pts = [(r[key], r[OBJECTIVE]) for r in rows
                   if r["status"] == status and r[OBJECTIVE] is not None
                   and isinstance(r[key], (int, float))]
            if pts:
                ax.scatter(*zip(*pts), marker=marker, label=label)
        ax.axhline(0.0, color="grey", lw=0.8)
        xs = sorted({r[key] for r in rows if isinstance(r[key], (int, float))})
        if xs and len(xs) <= 10 and (axes[key][0] in ("grid", "choice")):
            ax.set_xticks(xs)  # a grid's own values, not a continuous scale's
        ax.set_xlabel(key)
        if axes[key][0] == "loguniform":
            ax.set_xscale("log")
        ax.set_ylabel("validation reward/step over ER")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "objective.png", dpi=110)
    plt.close(fig)


def _geometric(how, xs):
    """Whether an axis reads best on a log scale: loguniform, or a grid of positive values
    spanning a factor of 8 or more (0.001 … 0.016)."""
    return how == "loguniform" or (len(xs) > 2 and min(xs) > 0 and max(xs) / min(xs) >= 8)


def _plot_cohort(out, axes, rows, objective):
    """The difference against each axis: on the same patients (paired 95 % interval) as
    points joined along the axis, one line per value of the other axes; between arms as a
    study of different people would see it (Welch's 95 % interval) as grey bars behind."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(axes)
    fig, panels = plt.subplots(1, len(keys), figsize=(5.0 * len(keys), 4.0), squeeze=False)
    done = [r for r in rows if r["status"] == "done" and r.get("difference_pct") is not None]
    for ax, key in zip(panels[0], keys):
        pts = [r for r in done if isinstance(r[key], (int, float))]
        xs = sorted({r[key] for r in pts})
        log = _geometric(axes[key][0], xs)
        others = [k for k in keys if k != key]
        groups = {}
        for r in pts:
            groups.setdefault(tuple(r[k] for k in others), []).append(r)
        for i, (g, members) in enumerate(sorted(groups.items(), key=lambda kv: str(kv[0]))):
            members.sort(key=lambda r: r[key])
            # Each line a little to the side of the last, so that the bars do not overlap.
            shift = (i - (len(groups) - 1) / 2) * 0.03
            x = [r[key] * (10 ** shift) if log else r[key] + shift * (xs[-1] - xs[0] or 1)
                 for r in members]
            for xi, r in zip(x, members):
                if r["ci95_low"] is not None:
                    ax.plot([xi, xi], [r["ci95_low"], r["ci95_high"]], color="0.8", lw=3,
                            zorder=1, solid_capstyle="butt")
            y = [r["paired_difference_pct"] for r in members]
            err = [[r["paired_difference_pct"] - r["paired_ci95_low"] for r in members],
                   [r["paired_ci95_high"] - r["paired_difference_pct"] for r in members]]
            label = ", ".join(f"{k.split('.')[-1]} {v:g}" if isinstance(v, (int, float))
                              else f"{k} {v}" for k, v in zip(others, g)) or "paired"
            ax.errorbar(x, y, yerr=err, fmt="o-", ms=4, lw=1, capsize=2, label=label, zorder=2)
        ax.plot([], [], color="0.8", lw=3, label="between arms, Welch 95 %")
        ax.axhline(0.0, color="grey", lw=0.8)
        if log:
            ax.set_xscale("log")
            ax.minorticks_off()
        if xs and len(xs) <= 10 and axes[key][0] in ("grid", "choice"):
            ax.set_xticks(xs, [f"{x:g}" for x in xs])
        ax.set_xlabel(key)
        ax.set_ylabel("difference, percentage points\n(same patients: paired 95 %)")
        ax.legend(fontsize=7)
    fig.suptitle(objective, fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "objective.png", dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m ar3n_gym.sweep",
                                description="A sweep of AR3n training runs on Ray Tune.")
    p.add_argument("spec", help="the sweep's spec (TOML; see the module's docstring)")
    p.add_argument("--out", default="sweep-out", help="the output directory (default: sweep-out)")
    a = p.parse_args(argv)
    try:
        spec = load_spec(a.spec)
    except SpecError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    s = run(spec, a.out)
    print(f"{s['points']} points: {s['done']} done, {s['stopped']} stopped early, "
          f"{s['failed']} failed; Ray started in {s['ray_startup_s']:.1f} s, the sweep took "
          f"{s['sweep_s']:.1f} s; {a.out}/points.csv")
    if s["kind"] == "cohort":
        print(f"  {s['objective']}: resolved between arms at {s['resolved']} points, on the "
              f"same patients at {s['paired_resolved']}")
    for b in s.get("best", []):
        lo, hi = b["report_over_er_ci"]
        print(f"  best {b['rank']}: {b['id']} validation {b[OBJECTIVE]:+.4f}/step over ER; "
              f"report stream {b['report_over_er']:+.4f} [{lo:+.4f}, {hi:+.4f}] → {b['dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
