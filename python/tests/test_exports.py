"""The Parquet export loaded in one line by pandas and by polars (issue 25): a blinded offline
study on a real SQLite file, exported with `ar3n study export --format parquet`, read back
whole; every sample there, the blinded trials' kappa masked exactly as in the CSV export,
the measures beside them. Needs the `ar3n` binary (AR3N_BIN, or target/debug/ar3n) and
pandas, pyarrow and polars (pip install pandas pyarrow polars)."""

import glob
import json
import os
import re
import sqlite3
import subprocess
import tempfile

import pandas as pd
import polars as pl
import pytest

from test_env import ar3n_bin


def run(*args):
    out = subprocess.run([ar3n_bin(), *args], capture_output=True, text=True)
    assert out.returncode == 0, f"ar3n {args}: {out.stdout}\n{out.stderr}"
    return out.stdout


@pytest.fixture(scope="module")
def exported():
    with tempfile.TemporaryDirectory() as d:
        db = os.path.join(d, "s.sqlite")
        run("study", "init", db, "--name", "x", "--protocol", "paper-short", "--arms", "er,none", "--seed", "3")
        run("study", "run", db, "--offline", "--cohort", "2", "--sample-every", "5")
        csv_dir, pq_dir = os.path.join(d, "csv"), os.path.join(d, "pq")
        run("study", "export", db, "--out", csv_dir)
        run("study", "export", db, "--out", pq_dir, "--format", "parquet")
        yield db, csv_dir, pq_dir


def test_pandas_and_polars_read_every_table_alike(exported):
    db, _, pq = exported
    for table in ["studies", "subjects", "runs", "trials", "summaries", "samples", "gaps",
                  "trial_measures", "stroke_measures"]:
        path = os.path.join(pq, f"{table}.parquet")
        a, b = pd.read_parquet(path), pl.read_parquet(path)
        assert list(a.columns) == b.columns, table
        assert len(a) == b.height, table
    # Blinded: no arms table, as the CSV export.
    assert not os.path.exists(os.path.join(pq, "arms.parquet"))
    n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM samples").fetchone()[0]
    assert len(pd.read_parquet(os.path.join(pq, "samples.parquet"))) == n > 0


def test_the_masking_is_the_csv_exports(exported):
    _, csv, pq = exported
    for table in ["trials", "samples", "summaries"]:
        a = pd.read_csv(os.path.join(csv, f"{table}.csv"))
        b = pd.read_parquet(os.path.join(pq, f"{table}.parquet"))
        assert list(a.columns) == list(b.columns), table
        assert len(a) == len(b), table
        pd.testing.assert_frame_equal(a, b, check_dtype=False, check_exact=False, rtol=1e-12)
    s = pd.read_parquet(os.path.join(pq, "samples.parquet"))
    t = pd.read_parquet(os.path.join(pq, "trials.parquet"))
    blinded = set(t.loc[t.blinded == 1, "id"])
    assert blinded, "the paper-short protocol's T2 runs the arm"
    assert s.loc[s.trial.isin(blinded), "kappa"].isna().all()
    assert s.loc[~s.trial.isin(blinded), "kappa"].notna().all()
    assert t.loc[t.blinded == 1, "assistance"].str.startswith("arm ").all()


def test_the_measures_are_there_and_typed(exported):
    _, _, pq = exported
    m = pl.read_parquet(os.path.join(pq, "trial_measures.parquet"))
    assert m.schema["sparc"] == pl.Float64 and m.schema["speed_peaks"] == pl.Int64
    assert m["problem"].null_count() == m.height
    # A blinded trial's mean kappa is left out.
    t2 = m.filter(pl.col("phase") == "T2")
    assert t2.height > 0 and t2["mean_kappa"].null_count() == t2.height


def test_bids_motion_has_the_specifications_required_files_and_columns():
    """The BIDS specification's motion modality (1.9 on): dataset_description.json with Name
    and BIDSVersion, participants.tsv, and per recording a headerless _motion.tsv with one
    column per row of its _channels.tsv (name, component, type, tracked_point, units first,
    in that order) and a _motion.json with TaskName and SamplingFrequency."""
    with tempfile.TemporaryDirectory() as d:
        db = os.path.join(d, "s.sqlite")
        run("study", "init", db, "--name", "x", "--protocol", "paper-short", "--arms", "er,none", "--seed", "3")
        run("study", "run", db, "--offline", "--cohort", "1", "--sample-every", "5")
        out = os.path.join(d, "bids")
        run("study", "export", db, "--out", out, "--format", "bids")
        desc = json.load(open(os.path.join(out, "dataset_description.json")))
        assert desc["Name"] and desc["BIDSVersion"].startswith("1.")
        part = pd.read_csv(os.path.join(out, "participants.tsv"), sep="\t")
        assert list(part.columns)[0] == "participant_id"
        assert sorted(part.participant_id) == ["sub-V001A", "sub-V001B"]
        motions = sorted(glob.glob(os.path.join(out, "sub-*", "motion", "*_motion.tsv")))
        n_trials = sqlite3.connect(db).execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        assert len(motions) == n_trials
        entities = r"sub-[A-Za-z0-9]+_task-[A-Za-z0-9]+_tracksys-[A-Za-z0-9]+_acq-[A-Za-z0-9]+_run-[0-9]+_motion\.tsv$"
        for m in motions:
            assert re.search(entities, os.path.basename(m)), m
            ch = pd.read_csv(m.replace("_motion.tsv", "_channels.tsv"), sep="\t", keep_default_na=False)
            assert list(ch.columns[:5]) == ["name", "component", "type", "tracked_point", "units"]
            assert set(ch.type) <= {"ACCEL", "ANGACCEL", "GYRO", "JNTANG", "LATENCY", "MAGN", "MISC", "ORNT", "POS", "VEL"}
            assert set(ch.component) <= {"x", "y", "z", "quat_x", "quat_y", "quat_z", "quat_w", "n/a"}
            data = pd.read_csv(m, sep="\t", header=None, na_values="n/a")
            assert data.shape[1] == len(ch), m
            side = json.load(open(m.replace("_motion.tsv", "_motion.json")))
            assert side["TaskName"] == "tracing" and side["SamplingFrequency"] == 200.0
            assert side["MotionChannelCount"] == len(ch)
            # Blinded: the arm's trials (T2) carry no kappa channel.
            assert ("kappa" in set(ch.name)) == ("T2" not in side["TaskDescription"]), m
        # Written whole or not at all: a second export into the same place is refused.
        again = subprocess.run([ar3n_bin(), "study", "export", db, "--out", out, "--format", "bids"],
                               capture_output=True, text=True)
        assert again.returncode != 0 and "exists already" in again.stderr


def test_a_patients_course_exports_alone_as_parquet_and_as_bids_sessions():
    """Per patient (`ar3n patient export`): a course of two sessions held, beside a study in
    the same database; the Parquet tables hold only the patient's rows, `sessions` one row
    per session held, and BIDS puts each session in its own ses-NN directory."""
    with tempfile.TemporaryDirectory() as d:
        db = os.path.join(d, "clinic.sqlite")
        run("study", "init", db, "--name", "x", "--protocol", "paper-short", "--arms", "er,none", "--seed", "3")
        run("study", "run", db, "--offline", "--cohort", "1", "--sample-every", "5")
        run("patient", "add", db, "P01", "--plan", "paper-short", "--assistance", "er",
            "--weekdays", "mon,thu", "--weeks", "1", "--start", "2027-01-04")
        for day in ["2027-01-04", "2027-01-07"]:
            run("patient", "session", db, "P01", "--offline", "--date", day, "--sample-every", "5")
        pq = os.path.join(d, "pq")
        run("patient", "export", db, "P01", "--out", pq, "--format", "parquet")
        sessions = pd.read_parquet(os.path.join(pq, "sessions.parquet"))
        assert list(sessions.session) == [1, 2] and set(sessions.patient_code) == {"P01"}
        assert list(pl.read_parquet(os.path.join(pq, "sessions.parquet"))["held_date"]) == ["2027-01-04", "2027-01-07"]
        c = sqlite3.connect(db)
        mine = c.execute("SELECT COUNT(*) FROM samples x JOIN trials t ON x.trial = t.id JOIN runs r ON t.run = r.id "
                         "JOIN subjects s ON r.subject = s.id WHERE s.code LIKE 'P01-s%'").fetchone()[0]
        assert 0 < mine < c.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
        assert len(pl.read_parquet(os.path.join(pq, "samples.parquet"))) == mine
        subjects = pd.read_parquet(os.path.join(pq, "subjects.parquet"))
        assert sorted(subjects.code) == ["P01-s01", "P01-s02"]
        m = pd.read_parquet(os.path.join(pq, "trial_measures.parquet"))
        assert set(m.subject) == {"P01-s01", "P01-s02"} and m.mean_kappa.notna().any()
        bids = os.path.join(d, "bids")
        said = run("patient", "export", db, "P01", "--out", bids, "--format", "bids")
        assert "BIDS-motion: 2 sessions, 8 recordings" in said, said
        part = pd.read_csv(os.path.join(bids, "participants.tsv"), sep="\t")
        assert list(part.participant_id) == ["sub-P01"]
        ses = pd.read_csv(os.path.join(bids, "sub-P01", "sub-P01_sessions.tsv"), sep="\t")
        assert list(ses.session_id) == ["ses-01", "ses-02"]
        for s in ["01", "02"]:
            files = glob.glob(os.path.join(bids, "sub-P01", f"ses-{s}", "motion", f"sub-P01_ses-{s}_task-tracing_*_motion.tsv"))
            assert len(files) == 4, files  # paper-short: T0–T3, a trial each


def test_the_filter_is_scipys_filtfilt_with_the_documented_padding(exported):
    """docs/measures.md gives the scipy call that reproduces the path length and the peak
    speed: butter(2, 10, fs=fs), filtfilt with odd padding of ceil(3·fs/fc) samples (not
    scipy's default of 9), np.gradient. Checked on every trial of the exported study."""
    import math

    import numpy as np
    from scipy.signal import butter, filtfilt

    db, _, pq = exported
    m = pd.read_parquet(os.path.join(pq, "trial_measures.parquet"))
    s = pd.read_parquet(os.path.join(pq, "samples.parquet"))
    subjects = pd.read_parquet(os.path.join(pq, "subjects.parquet"))
    t = pd.read_parquet(os.path.join(pq, "trials.parquet")).merge(
        subjects[["id", "code"]].rename(columns={"id": "subject"}), on="subject")
    worst, worst_default = 0.0, 0.0
    for _, r in m.iterrows():
        trial = t[(t.code == r.subject) & (t.trial_id == r.trial)]
        assert len(trial) == 1, (r.subject, r.trial)
        x = s[s.trial == trial.id.iloc[0]].sort_values("tick")
        fs = 1000.0 / np.diff(x.tick).min()
        b, a = butter(2, 10, fs=fs)
        padlen = min(math.ceil(3 * fs / 10), len(x) - 1)

        def length_and_peak(**kw):
            xs, ys = filtfilt(b, a, x.x.values, **kw), filtfilt(b, a, x.y.values, **kw)
            v = np.hypot(np.gradient(xs, 1 / fs), np.gradient(ys, 1 / fs))
            return np.hypot(np.diff(xs), np.diff(ys)).sum(), v.max()

        def off(got):
            return max(abs(got[0] - r.path_length_cm) / r.path_length_cm,
                       abs(got[1] - r.peak_speed_cm_s) / r.peak_speed_cm_s)

        worst = max(worst, off(length_and_peak(padtype="odd", padlen=padlen)))
        worst_default = max(worst_default, off(length_and_peak()))
    assert worst < 1e-9, worst
    # scipy's default padding gives other figures: the padding is what the docs must say.
    assert worst_default > 1e-4, worst_default
