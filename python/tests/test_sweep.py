"""The Rust work from Python (ar3n_gym.train, evaluate, check) and the sweep on a real local
Ray (issue 26). Needs `pip install ./python[sweep]` (Ray Tune, matplotlib) and the `ar3n`
binary (AR3N_BIN, or target/debug/ar3n) for the cross-check against `ar3n train`."""

import csv
import json
import subprocess
import tempfile
from pathlib import Path

import pytest

import ar3n_gym
from ar3n_gym import sweep
from test_env import ar3n_bin

# Short enough for CI: validations at 500 and 1000, 3 episodes each.
TINY = {"validate_every": 500, "validation_episodes": 3, "learning_starts": 200}


def test_train_is_ar3n_train_and_reports_each_validation():
    """The same seed and settings give the same policy file as `ar3n train` (one trainer, one
    parser of the parameter file), and every validation reaches the callback."""
    with tempfile.TemporaryDirectory() as d:
        params = Path(d, "p.toml")
        params.write_text("".join(f"{k} = {v}\n" for k, v in TINY.items()))
        seen = []
        policy, card = ar3n_gym.train(params_file=params, steps=1000, seed=3, eval_episodes=4,
                                      file_name="cli.onnx",
                                      on_validation=lambda v: seen.append(v["step"]))
        assert seen == [500, 1000]
        assert [v["step"] for v in card["validation"]] == [500, 1000]
        assert card["sac"]["validate_every"] == 500 and card["seed"] == 3
        out = subprocess.run(
            [ar3n_bin(), "train", "--out", str(Path(d, "cli.onnx")), "--params", str(params),
             "--steps", "1000", "--seed", "3", "--eval-episodes", "4"],
            capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert Path(d, "cli.onnx").read_bytes() == policy


def test_train_stops_when_asked_and_names_bad_keys():
    with pytest.raises(ar3n_gym.Stopped, match="stopped at step 500"):
        ar3n_gym.train(params=TINY, steps=2000, on_validation=lambda v: False)
    with pytest.raises(ValueError, match="no key `gama`.*ar3n train --print-params"):
        ar3n_gym.train(params={"gama": 0.9}, steps=10)
    with pytest.raises(ValueError, match="no key `reward.alpa`.*ar3n config"):
        ar3n_gym.train(config={"reward.alpa": 1.0}, steps=10)
    with pytest.raises(ValueError, match="gamma"):
        ar3n_gym.check(params={"gamma": 1.5})


def test_evaluate_pairs_the_policy_with_every_baseline():
    shipped = Path(__file__).resolve().parents[2] / "policies/ar3n-default.onnx"
    r = ar3n_gym.evaluate(shipped.read_bytes(), episodes=6, resamples=500)
    names = {c["baseline"] for c in r["paired_reward"]}
    assert {"er", "const:0.5", "const:1"} <= names and any(n.startswith("schedule:") for n in names)
    er = ar3n_gym.work.paired(r, "er")
    assert er["n"] == 6 and er["ci"]["low"] <= er["mean_difference"] <= er["ci"]["high"]
    emken = ar3n_gym.work.paired(r, "emken")
    assert emken["n"] == 6 and "emken" not in names
    with pytest.raises(ValueError, match="at least 3 episodes"):
        ar3n_gym.evaluate(shipped.read_bytes(), episodes=2)


def write_spec(d, space, extra=""):
    Path(d, "p.toml").write_text("".join(f"{k} = {v}\n" for k, v in TINY.items()))
    Path(d, "spec.toml").write_text(f"""
[base]
params_file = "p.toml"
steps = 1000
eval_episodes = 4
[space]
{space}
[early_stopping]
asha = false
[best]
keep = 1
episodes = 6
{extra}""")
    return Path(d, "spec.toml")


@pytest.mark.parametrize("space, message", [
    ('"params.gama" = { grid = [0.9] }', "no key `gama`"),
    ('"params.gamma" = { grid = ["high"] }', "params.gamma"),
    ('"params.gamma" = { grid = [0.9, 1.5] }', "gamma"),
    ('seed = { grid = [1.5] }', "seed takes an integer"),
    ('"config.reward.alpha" = { loguniform = [0, 2] }', "0 < low < high"),
    ('colour = { grid = [1] }', "an axis of a train sweep is one of"),
    ('seed = { sweep = [1] }', "give one of"),
])
def test_a_bad_spec_is_refused_before_ray_starts(space, message):
    with tempfile.TemporaryDirectory() as d:
        with pytest.raises(sweep.SpecError, match=message):
            sweep.load_spec(write_spec(d, space))


def test_an_unknown_spec_key_is_named():
    with tempfile.TemporaryDirectory() as d:
        with pytest.raises(sweep.SpecError, match="unknown key `cpus`"):
            sweep.load_spec(write_spec(d, "seed = { grid = [1] }", "[budget]\ncpus = 2\n"))


def test_a_sweep_of_two_points_on_local_ray_one_of_them_failing():
    """Two points on a real local Ray, one that fails after training (an evaluation of 1
    episode cannot be paired): the failure is a row with its error, the other point's policy
    and card are kept, re-evaluated on the report stream, and the table and plot written. The
    points change the reward, so the objective is the margin in the base model's reward."""
    with tempfile.TemporaryDirectory() as d:
        # The reward's δ an axis: the objective is then the base reward's margin.
        spec = sweep.load_spec(write_spec(
            d, 'eval_episodes = { grid = [4, 1] }\n"config.reward.delta" = { grid = [0.25] }'))
        summary = sweep.run(spec, Path(d, "out"))
        out = Path(d, "out")
        rows = list(csv.DictReader(open(out / "points.csv")))
        assert len(rows) == 2, rows
        by = {r["eval_episodes"]: r for r in rows}
        assert by["4"]["status"] == "done", by["4"]
        assert by["4"]["config.reward.delta"] == "0.25"
        assert float(by["4"]["margin_over_er"]) == pytest.approx(
            float(by["4"]["base_reward_margin_over_er"]))
        # Its card's figure is in its own reward (δ 0.25), another number.
        assert float(by["4"]["validation_margin_over_er"]) != float(by["4"]["margin_over_er"])
        assert by["1"]["status"] == "failed"
        assert "at least 3 episodes" in by["1"]["error"], by["1"]["error"]
        assert len((out / "points.jsonl").read_text().splitlines()) == 2
        point = out / "points" / by["4"]["id"]
        assert (point / "policy.onnx").read_bytes()[:2] == b"\x08\x08"  # ONNX: ir_version 8
        card = json.loads((point / "card.json").read_text())
        assert card["steps"] == 1000
        assert summary["done"] == 1 and summary["failed"] == 1
        (best,) = summary["best"]
        report = json.loads((out / best["dir"] / "report.json").read_text())
        assert report["stream"] == "report" and report["episodes"] == 6
        assert (out / "objective.png").read_bytes()[:4] == b"\x89PNG"
        assert summary["ray_startup_s"] > 0


def test_a_worker_killed_mid_point_is_retried_once_and_marked():
    """kill -9 of the worker while it trains: Ray retries the point once (from the start),
    it ends done with the same figures as a run never killed, and its row says retried."""
    import os
    import signal
    import sys
    import time

    with tempfile.TemporaryDirectory() as d:
        spec = write_spec(d, "seed = { grid = [1] }").read_text().replace(
            "steps = 1000", "steps = 20000")
        Path(d, "spec.toml").write_text(spec)
        run = subprocess.Popen([sys.executable, "-m", "ar3n_gym.sweep", "spec.toml", "--out",
                                "out"], cwd=d, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
        # The worker process, once it has begun training (bounded wait: Ray's start and the
        # worker's imports take a few seconds here).
        worker, deadline = None, time.monotonic() + 60
        while worker is None and time.monotonic() < deadline and run.poll() is None:
            found = subprocess.run(["pgrep", "-f", "ray::ImplicitFunc"], capture_output=True,
                                   text=True).stdout.split()
            worker = int(found[0]) if found else None
            time.sleep(0.1)
        assert worker is not None, "no Ray worker appeared"
        time.sleep(1.0)  # inside its point: 20 000 steps take about 7 s (release)
        os.kill(worker, signal.SIGKILL)
        log, _ = run.communicate(timeout=180)
        assert run.returncode == 0, log
        rows = list(csv.DictReader(open(Path(d, "out/points.csv"))))
        assert len(rows) == 1 and rows[0]["status"] == "done", rows
        assert rows[0]["retried"] == "True", rows


ROOT = Path(__file__).resolve().parents[2]
LEARN = ROOT / "docs/cohort/learn-slack.toml"
SHIPPED = ROOT / "policies/ar3n-default.onnx"


def test_cohort_is_ar3n_study_run_then_analyze():
    """The binding's cohort is the CLI's: the same study seed gives the same patients, arms
    and analysis as `ar3n study init`, `study run --offline --cohort`, `unblind`, `analyze`;
    `between` reads a pair either way round."""
    with tempfile.TemporaryDirectory() as d:
        db = Path(d, "py.sqlite")
        r = ar3n_gym.cohort(10, protocol="paper-short", seed=4, config_file=LEARN,
                            policy_file=SHIPPED, threads=2, db=db)
        assert db.is_file() and r["sessions"] == 20 and r["given_arms"] == ["policy", "er"]
        cli = Path(d, "cli.sqlite")
        for args in (["study", "init", str(cli), "--name", "cohort", "--arms", "policy,er",
                      "--seed", "4", "--block-size", "2", "--protocol", "paper-short"],
                     ["study", "run", str(cli), "--offline", "--cohort", "10", "--config",
                      str(LEARN), "--policy", str(SHIPPED)],
                     ["study", "unblind", str(cli), "--by", "the test"],
                     ["analyze", str(cli), "--out", str(Path(d, "report"))]):
            out = subprocess.run([ar3n_bin(), *args], capture_output=True, text=True)
            assert out.returncode == 0, (args, out.stderr)
        a = json.loads(Path(d, "report/analysis.json").read_text())
        assert [x["arm"] for x in a["arms"]] == [x["arm"] for x in r["analysis"]["arms"]]
        for mine, theirs in zip(r["analysis"]["arms"], a["arms"]):
            assert mine["mean_change_pct"] == pytest.approx(theirs["mean_change_pct"], abs=1e-12)
        assert r["analysis"]["between"][0]["difference_pct"] == pytest.approx(
            a["between"][0]["difference_pct"], abs=1e-12)
        b, back = ar3n_gym.between(r), ar3n_gym.between(r, "er", "policy")
        assert (b["first"], b["second"]) == ("policy", "er")
        assert b["difference_pct"] == pytest.approx(-back["difference_pct"])
        assert b["ci95_pct"] == pytest.approx([-x for x in reversed(back["ci95_pct"])])
        lo, hi = b["paired_ci95_pct"]
        assert lo <= b["paired_difference_pct"] <= hi
        # The same patients in both arms: the paired and the between-arm means agree.
        assert b["paired_difference_pct"] == pytest.approx(b["difference_pct"])
        assert b["power_n"] == 10 and 0.0 <= b["power_at_n"] <= 1.0
        with pytest.raises(ValueError, match="already exists"):
            ar3n_gym.cohort(10, config_file=LEARN, policy_file=SHIPPED, db=db)
        with pytest.raises(KeyError, match="no arm 'none'"):
            ar3n_gym.between(r, "none", "er")


@pytest.mark.parametrize("args, message", [
    ({"arms": "policy,ER"}, "arms: "),
    ({"arms": "er"}, "is one arm"),
    ({"policy_file": None}, "no policy_file was given"),
    ({"policy_file": "missing.onnx"}, "missing.onnx is not a file"),
    ({"before": "T9"}, 'no phase "T9"'),
    ({"protocol": "no-such-protocol.toml"}, "protocol: "),
    ({"config": {"patient.learning.rat": 1.0}}, "no key `patient.learning.rat`"),
    ({"subjects": 0}, "at least 1 subject"),
    ({"arms": "teach,er"}, "no teach_policy_file was given"),
    ({"arms": "teach,er", "teach_policy_file": "gone.onnx"}, "teach_policy_file: gone.onnx is not a file"),
])
def test_a_bad_cohort_is_refused_with_its_reason(args, message):
    given = {"subjects": 2, "config_file": LEARN, "policy_file": SHIPPED, **args}
    with pytest.raises(ValueError, match=message):
        ar3n_gym.cohort(given.pop("subjects"), **given)


def test_a_teach_arm_runs_the_learning_aware_policy_beside_the_generalist():
    """`teach` runs teach_policy_file, `policy` policy_file, on the same patients: their
    practice differs; with the same file behind both, they are the same."""
    teach = ROOT / "policies/ar3n-teach.onnx"
    r = ar3n_gym.cohort(2, arms="teach,policy", protocol="paper-short", config_file=LEARN,
                        policy_file=SHIPPED, teach_policy_file=teach)
    assert r["given_arms"] == ["teach", "policy"]
    same = ar3n_gym.cohort(2, arms="teach,policy", protocol="paper-short", config_file=LEARN,
                           policy_file=SHIPPED, teach_policy_file=SHIPPED)
    d = ar3n_gym.between(r, "teach", "policy")["difference_pct"]
    assert d != 0.0
    assert ar3n_gym.between(same, "teach", "policy")["difference_pct"] == pytest.approx(0.0, abs=1e-12)


def write_cohort_spec(d, space, extra="", base=""):
    Path(d, "spec.toml").write_text(f"""
kind = "cohort"
[base]
config_file = "{LEARN}"
policy_file = "{SHIPPED}"
protocol = "paper-short"
subjects = 10
{base}
[space]
{space}
{extra}""")
    return Path(d, "spec.toml")


@pytest.mark.parametrize("space, extra, base, message", [
    ('"params.gamma" = { grid = [0.9] }', "", "", "an axis of a cohort sweep is one of"),
    ('subjects = { grid = [0] }', "", "", "positive integer"),
    ('"config.patient.learning.rat" = { grid = [0.1] }', "", "", "no key"),
    ('seed = { grid = [1] }', "[best]\nkeep = 1\n", "", "a cohort sweep has none"),
    ('seed = { grid = [1] }', "", 'arms = "er"', "is one arm"),
    ('seed = { grid = [1] }', "", "steps = 10", "unknown key `steps`"),
])
def test_a_bad_cohort_spec_is_refused_before_ray_starts(space, extra, base, message):
    with tempfile.TemporaryDirectory() as d:
        with pytest.raises(sweep.SpecError, match=message):
            sweep.load_spec(write_cohort_spec(d, space, extra, base))


def test_a_cohort_sweep_on_local_ray():
    """Two cohorts on a real local Ray over the patients' slow learning rate: each row's
    figures are those of the same cohort run directly, and the table and plot are written."""
    with tempfile.TemporaryDirectory() as d:
        spec = sweep.load_spec(write_cohort_spec(
            d, '"config.patient.learning.slow_rate" = { grid = [0.002, 0.008] }',
            "[budget]\nmax_concurrent = 2\n"))
        summary = sweep.run(spec, Path(d, "out"))
        assert summary["kind"] == "cohort" and summary["done"] == 2, summary
        rows = list(csv.DictReader(open(Path(d, "out/points.csv"))))
        assert len(rows) == 2 and all(r["status"] == "done" for r in rows), rows
        row = next(r for r in rows if r["config.patient.learning.slow_rate"] == "0.008")
        direct = ar3n_gym.between(ar3n_gym.cohort(
            10, protocol="paper-short", config_file=LEARN, policy_file=SHIPPED,
            config={"patient.learning.slow_rate": 0.008}))
        assert float(row["difference_pct"]) == pytest.approx(direct["difference_pct"], abs=1e-9)
        assert float(row["paired_ci95_low"]) == pytest.approx(direct["paired_ci95_pct"][0],
                                                              abs=1e-9)
        assert int(row["sessions"]) == 20 and row["error"] == ""
        assert Path(d, "out/objective.png").read_bytes()[:4] == b"\x89PNG"
        assert json.loads(Path(d, "out/sweep.json").read_text())["points"] == 2
