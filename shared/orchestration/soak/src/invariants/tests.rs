use super::growth::{Grown, Resource, grows};
use super::sessions::{SessionProblem, check_summaries};
use super::*;
use crate::types::Resources;
use ar3n_core::EpisodeMetrics;
use ar3n_session::{Interruption, TrialSummary};
use std::path::Path;

fn state() -> DeviceState {
    let mut s = DeviceState::zeroed();
    s.position = [f64::NAN, 0.0];
    s
}

type Example = (Violation, Invariant, String);

/// One violation of each kind (every variant and sub-variant), with its invariant and
/// the message the soak printed for it before violations were typed.
fn one_of_each() -> Vec<Example> {
    let mut all = force_finite_and_summaries();
    all.extend(growth_shm_and_faults());
    all.extend(policy_and_the_rest());
    all
}

fn force_finite_and_summaries() -> Vec<Example> {
    vec![
        (
            Violation::ForceAfterServoDied {
                force_n: 0.25,
                after_ms: 7.04,
                expiry_ms: 6.5,
            },
            Invariant::NoForceAfterServoDeath,
            "the device applied 0.250 N 7.0 ms after the servo died (expiry 6.5 ms)".into(),
        ),
        (
            NonFinite::DeviceState(state()).into(),
            Invariant::Finite,
            format!("non-finite device state {:?}", state()),
        ),
        (
            NonFinite::Gain(1.5).into(),
            Invariant::Finite,
            "policy gain out of range: 1.5".into(),
        ),
        (
            SessionError {
                file: "s.jsonl".into(),
                line: Some(3),
                problem: SessionProblem::InterruptedWithoutReason,
            }
            .into(),
            Invariant::Summaries,
            "trial summaries: s.jsonl line 3: interrupted without a reason".into(),
        ),
        (
            SummaryViolation::NotMarked {
                session: 2,
                trial: 7,
                fault: FaultKind::KillDevice,
            }
            .into(),
            Invariant::Summaries,
            "session 2 trial 7 was hit by kill-device but its summary is not marked interrupted"
                .into(),
        ),
        (
            SummaryViolation::CheckpointLeft.into(),
            Invariant::Summaries,
            "a trial checkpoint was left behind: its summary was never written".into(),
        ),
    ]
}

fn growth_shm_and_faults() -> Vec<Example> {
    vec![
        (
            Growth {
                of: Grown::Process {
                    daemon: Daemon::Servo,
                    pid: 41,
                    resource: Resource::Fds,
                },
                first: 50,
                last: 90,
            }
            .into(),
            Invariant::NoGrowth,
            "servo (pid 41) fds 50 → 90".into(),
        ),
        (
            Growth {
                of: Grown::ShmFiles,
                first: 43,
                last: 60,
            }
            .into(),
            Invariant::NoGrowth,
            "shared-memory files 43 → 60".into(),
        ),
        (
            Violation::ShmLeft(vec!["a".into(), "b".into()]),
            Invariant::NoShmLeft,
            "2 files: a, b".into(),
        ),
        (
            FaultViolation::NoRecovery {
                index: 4,
                kind: FaultKind::CpuLoad,
            }
            .into(),
            Invariant::FaultsRecovered,
            "fault 4 (cpu-load): no recovery within 30 s".into(),
        ),
        (
            FaultViolation::SupervisionGaveUp("servo: exited".into()).into(),
            Invariant::FaultsRecovered,
            "supervision gave up: servo: exited".into(),
        ),
    ]
}

fn policy_and_the_rest() -> Vec<Example> {
    let status = <ExitStatus as std::os::unix::process::ExitStatusExt>::from_raw(256);
    vec![
        (
            PolicyViolation::SwapFailed {
                file: "/p/soak-b.onnx".into(),
                message: "refused".into(),
            }
            .into(),
            Invariant::PolicyBehaved,
            "policy swap to /p/soak-b.onnx failed: refused".into(),
        ),
        (
            PolicyViolation::BadFileActivated {
                before: 0xab,
                after: 0xcd,
            }
            .into(),
            Invariant::PolicyBehaved,
            "a bad policy file changed the active policy (00000000000000ab → 00000000000000cd)"
                .into(),
        ),
        (
            RecordingViolation::Missing {
                session_id: 7,
                trial_id: 2,
            }
            .into(),
            Invariant::Recorded,
            "session 7 trial 2 is not in the recording".into(),
        ),
        (
            RecordingViolation::NotAccounted {
                session_id: 7,
                trial_id: 3,
                samples: 900,
                gap_ticks: 50,
                ticks: Some(1000),
            }
            .into(),
            Invariant::Recorded,
            "session 7 trial 3: 900 samples and 50 gap ticks recorded, 1000 ticks ran".into(),
        ),
        (
            OtherViolation::StoppedOnRequest.into(),
            Invariant::NothingElse,
            "stopped on request before the end".into(),
        ),
        (
            OtherViolation::NextSession(ar3n_system::StartError::Unknown(ar3n_msg::Daemon::Task))
                .into(),
            Invariant::NothingElse,
            "cannot start the next session: no daemon task is supervised".into(),
        ),
        (
            OtherViolation::MonitorFailed(crate::MonitorError::Node(ar3n_msg::NodeError::Name {
                node: "soak monitor".into(),
                source: ar3n_msg::iceoryx2::prelude::SemanticStringError::InvalidContent,
            }))
            .into(),
            Invariant::NothingElse,
            "the monitor failed: `soak monitor` is not a valid iceoryx2 node name: \
             SemanticStringError::InvalidContent"
                .into(),
        ),
        (
            OtherViolation::MonitorPanicked.into(),
            Invariant::NothingElse,
            "the monitor panicked".into(),
        ),
        (
            OtherViolation::MonitorNeverRan.into(),
            Invariant::NothingElse,
            "the monitor never ran".into(),
        ),
        (
            OtherViolation::UncleanStop {
                daemon: Daemon::Task,
                status,
            }
            .into(),
            Invariant::NothingElse,
            "task did not stop cleanly at the end: exit code 1".into(),
        ),
    ]
}

#[test]
fn each_violation_lands_in_its_invariant_with_its_message() {
    let mut all = Violations::default();
    for (v, inv, words) in one_of_each() {
        assert_eq!(v.invariant(), inv, "{v}");
        assert_eq!(v.to_string(), words);
        all.push(v);
    }
    let results = all.invariants();
    assert_eq!(results.len(), Invariant::ALL.len());
    for (r, inv) in results.iter().zip(Invariant::ALL) {
        let expected = one_of_each()
            .into_iter()
            .filter(|(_, i, _)| *i == inv)
            .map(|(_, _, w)| w)
            .collect::<Vec<_>>();
        assert_eq!(r.name, inv.name());
        assert!(!r.ok, "{}", r.name);
        assert_eq!(r.violations, expected.len() as u64);
        assert_eq!(r.dropped, 0);
        assert_eq!(r.detail, expected.join("; "));
    }
}

#[test]
fn every_invariant_holds_without_violations() {
    let results = Violations::default().invariants();
    assert_eq!(
        results.iter().map(|r| r.name).collect::<Vec<_>>(),
        [
            "no force while the servo is dead past the command expiry",
            "every value finite",
            "every trial summary whole, in order, and interrupted where a fault hit it",
            "no resource grows steadily",
            "no shared memory left after shutdown",
            "every fault reached its safe state and recovered",
            "policy swaps and refusals behaved",
            "every completed trial recorded with all its samples, or its gaps counted",
            "nothing else went wrong",
        ]
    );
    for r in results {
        assert!(r.ok && r.detail == "held" && r.violations == 0 && r.dropped == 0);
    }
}

#[test]
fn counts_stay_complete_past_the_example_cap() {
    let mut vs = Violations::default();
    for k in 0..1000 {
        vs.push(NonFinite::Gain(2.0 + k as f64));
    }
    vs.push(OtherViolation::MonitorNeverRan);
    let t = vs.tally(Invariant::Finite);
    assert_eq!(t.count, 1000);
    assert_eq!(t.examples.len(), EXAMPLES_KEPT);
    assert_eq!(t.dropped(), 1000 - EXAMPLES_KEPT as u64);
    // The first ones are the examples.
    assert_eq!(t.examples[0].to_string(), "policy gain out of range: 2");
    let results = vs.invariants();
    let finite = &results[Invariant::Finite as usize];
    assert!(!finite.ok);
    assert_eq!(finite.violations, 1000);
    assert_eq!(finite.dropped, 980);
    assert!(
        finite
            .detail
            .ends_with("; and 980 more not kept (1000 in all)"),
        "{}",
        finite.detail
    );
    assert_eq!(
        finite.detail.matches("policy gain out of range").count(),
        20
    );
    // The other invariants are not touched by the flood.
    let other = &results[Invariant::NothingElse as usize];
    assert_eq!((other.violations, other.dropped), (1, 0));
    assert!(results[Invariant::NoGrowth as usize].ok);
}

#[test]
fn merging_adds_counts_and_keeps_examples_up_to_the_cap() {
    let mut main = Violations::default();
    let mut mon = Violations::default();
    for _ in 0..15 {
        main.push(SummaryViolation::CheckpointLeft);
    }
    for _ in 0..30 {
        mon.push(SummaryViolation::CheckpointLeft);
    }
    mon.push(Violation::ShmLeft(vec!["x".into()]));
    main.merge(mon);
    let t = main.tally(Invariant::Summaries);
    assert_eq!(t.count, 45);
    assert_eq!(t.examples.len(), EXAMPLES_KEPT);
    assert_eq!(main.tally(Invariant::NoShmLeft).count, 1);
}

fn summary(
    index: usize,
    trial_id: u64,
    interrupted: bool,
    reason: Option<Interruption>,
) -> TrialSummary {
    TrialSummary {
        session: "soak".into(),
        index,
        trial: "policy".into(),
        repetition: 0,
        shape: "triangle".into(),
        assistance: "policy".into(),
        blinded: false,
        trial_id,
        seed: 3,
        ticks: 1000,
        interrupted,
        interruption: reason,
        lost_ticks: 0,
        unsafe_ticks: 0,
        metrics: EpisodeMetrics {
            shape: "triangle".into(),
            seed: 3,
            steps: 10,
            duration_s: 0.2,
            completed: !interrupted,
            total_reward: -1.0,
            mean_reward: -0.1,
            rms_error_cm: 0.1,
            mean_error_cm: 0.1,
            max_error_cm: 0.2,
            path_length_ratio: 1.0,
            mean_force_n: 0.3,
            rms_force_n: 0.3,
            impulse_n_s: 0.05,
            mean_kappa: 0.4,
            mean_kappa_rate_sq: 0.01,
            assisted_fraction: 0.5,
            peak_force_n: 1.0,
            assist_on_errors_cm: vec![0.1],
            gain_onset_errors_cm: [vec![0.1], vec![], vec![]],
        },
    }
}

fn lines(rows: &[TrialSummary]) -> String {
    rows.iter()
        .map(|r| serde_json::to_string(r).unwrap() + "\n")
        .collect()
}

#[test]
fn whole_summaries_pass_with_their_interrupted_count() {
    let text = lines(&[
        summary(0, 1, false, None),
        summary(1, 2, true, Some(Interruption::DeviceRestarted)),
        summary(2, 3, false, None),
    ]);
    let c = check_summaries(&text, Some(3)).unwrap();
    assert_eq!((c.rows.len(), c.interrupted), (3, 1));
    // A session cut short by the end: no count expected.
    assert_eq!(check_summaries(&text, None).unwrap().rows.len(), 3);
    assert!(check_summaries("", None).unwrap().rows.is_empty());
}

#[test]
fn broken_summaries_name_the_line_and_the_problem() {
    let err = |text: &str, expected| {
        let (line, problem) = check_summaries(text, expected).unwrap_err();
        SessionError {
            file: "s.jsonl".into(),
            line,
            problem,
        }
        .to_string()
    };
    let good = lines(&[summary(0, 1, false, None)]);
    assert_eq!(
        err(&(good.clone() + "{not json\n"), None),
        format!(
            "s.jsonl line 2: not JSON ({})",
            serde_json::from_str::<serde_json::Value>("{not json").unwrap_err()
        )
    );
    let null = good.replace("\"rms_error_cm\":0.1", "\"rms_error_cm\":null");
    assert_eq!(
        err(&null, None),
        "s.jsonl line 1: a non-finite value (written as null)"
    );
    assert!(err("{\"index\": 0}\n", None).starts_with("s.jsonl line 1: not a trial summary ("));
    let skipped = lines(&[summary(0, 1, false, None), summary(2, 3, false, None)]);
    assert_eq!(
        err(&skipped, None),
        "s.jsonl line 2: trial index 2 where 1 was expected (a trial lost or repeated)"
    );
    let no_reason = lines(&[summary(0, 1, true, None)]);
    assert_eq!(
        err(&no_reason, None),
        "s.jsonl line 1: interrupted without a reason"
    );
    assert_eq!(
        err(&good, Some(4)),
        "s.jsonl: 1 trial summaries for a session of 4 trials"
    );
}

#[test]
fn an_unreadable_summaries_file_names_the_file() {
    let e = check_session(Path::new("/nonexistent/summaries.jsonl"), None).unwrap_err();
    assert!(matches!(e.problem, SessionProblem::Read(_)));
    assert!(
        e.to_string().starts_with("/nonexistent/summaries.jsonl: "),
        "{e}"
    );
}

#[test]
fn a_hit_trial_must_be_marked_interrupted_in_its_own_session() {
    let rows = [
        summary(0, 1, true, Some(Interruption::ServoFault { code: 5 })),
        summary(1, 2, false, None),
    ];
    let hit = |session, trial| Hit {
        session,
        trial,
        fault: FaultKind::KillServo,
    };
    let hits = [hit(0, 1), hit(0, 2), hit(1, 2), hit(0, 9)];
    let bad = unmarked(&rows, &hits, 0);
    assert_eq!(bad.len(), 1);
    assert_eq!(
        Violation::from(bad.into_iter().next().unwrap()).to_string(),
        "session 0 trial 2 was hit by kill-servo but its summary is not marked interrupted"
    );
}

#[test]
fn only_a_steady_rise_past_the_slack_grows() {
    assert!(!grows(&[1, 2, 3, 4, 5], 0), "too few samples");
    assert!(!grows(&[10; 12], 0), "flat");
    assert!(grows(&[10, 11, 12, 13, 14, 15, 16, 17, 18], 3));
    assert!(
        !grows(&[10, 11, 12, 13, 14, 15, 16, 17, 18], 10),
        "within the slack"
    );
    // Up and down: a third of the steps fall.
    assert!(!grows(&[10, 20, 12, 22, 14, 24, 16, 26, 18, 28], 3));
    // One step down in ten is still steady.
    assert!(grows(&[10, 11, 12, 13, 12, 14, 15, 16, 17, 18, 19], 3));
}

#[test]
fn growth_names_the_process_and_the_resource_in_order() {
    let r = |rss_kib, fds, threads| Resources {
        pid: 0,
        rss_kib,
        fds,
        threads,
    };
    let series = [
        Series {
            daemon: Daemon::Task,
            pid: 9,
            samples: (0..9).map(|k| r(8000, 50 + k * 2, 2)).collect(),
        },
        Series {
            daemon: Daemon::Device,
            pid: 12,
            // RSS rising by 16 MiB: past 8 MiB; threads by 3: past 2.
            samples: (0..9)
                .map(|k| r(10_000 + k * 2048, 50, 2 + k / 2))
                .collect(),
        },
        Series {
            daemon: Daemon::Servo,
            pid: 3,
            // 4 MiB: under the 8 MiB floor of the slack.
            samples: (0..9).map(|k| r(10_000 + k * 512, 50, 2)).collect(),
        },
    ];
    let shm: Vec<u64> = (0..9).map(|k| 40 + k).collect();
    let words: Vec<String> = growth(&series, &shm)
        .iter()
        .map(|g| g.to_string())
        .collect();
    assert_eq!(
        words,
        [
            "device (pid 12) RSS KiB 10000 → 26384",
            "device (pid 12) threads 2 → 6",
            "task (pid 9) fds 50 → 66",
            "shared-memory files 40 → 48",
        ]
    );
    assert!(growth(&[], &[43; 20]).is_empty());
}

/// The recording check on a real database: a trial with every tick accounted passes, one
/// with ticks unaccounted and one missing are found.
#[test]
fn the_recording_check_finds_missing_and_unaccounted_trials() {
    use ar3n_store::{Batch, RunInfo, Sample, Store, Summary, TrialInfo, TrialRecorder};
    let dir = std::env::temp_dir().join(format!("ar3n-soak-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("r.sqlite");
    let mut s = Store::open(&db).unwrap();
    let run = s
        .begin_run(&RunInfo {
            started_unix_ms: 0,
            software_version: "t".into(),
            instance: "t".into(),
            config_toml: String::new(),
            uid: Some("u".into()),
            subject: None,
        })
        .unwrap();
    let sample = Sample {
        t_ns: 0,
        position: [0.0; 2],
        desired: [0.0; 2],
        error_cm: 0.0,
        progress_cm: 0.0,
        kappa: 0.0,
        force: [0.0; 2],
        applied: [0.0; 2],
        flags: 0,
        fault: 0,
    };
    for (trial_id, recorded, ran) in [(1u64, 100u64, 120u64), (2, 100, 120)] {
        let info = TrialInfo {
            session: 9,
            trial_id,
            name: "T1".into(),
            shape: "circle".into(),
            assistance: "er".into(),
            patient_seed: 1,
            blinded: false,
        };
        let (key, _) = s.trial(run, &info).unwrap();
        let mut rec = TrialRecorder::new(key, None);
        let mut b = Batch::default();
        for tick in 0..recorded {
            rec.sample(&mut b, tick, sample);
        }
        // Trial 1's end counts its last ticks as a gap; trial 2's does not (a bug).
        if trial_id == 1 {
            rec.finish(&mut b, ran);
        }
        s.write(&mut b).unwrap();
        let summary = Summary {
            interrupted: false,
            interruption: None,
            readable: true,
            ticks: ran,
            json: "{}".into(),
            info: None,
        };
        s.finish(key, &summary).unwrap();
    }
    let sessions = [RecordedSession {
        session_id: 9,
        trials: vec![(1, 120), (2, 120), (3, 50)],
    }];
    let (totals, bad) = check_recording(&db, "u", &sessions);
    assert_eq!(totals.trials_checked, 2);
    assert_eq!(totals.samples, 200);
    assert_eq!(totals.gap_ticks, 20);
    let words: Vec<String> = bad.iter().map(|v| v.to_string()).collect();
    assert_eq!(
        words,
        [
            "session 9 trial 2: 100 samples and 0 gap ticks recorded, 120 ticks ran",
            "session 9 trial 3 is not in the recording"
        ]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
