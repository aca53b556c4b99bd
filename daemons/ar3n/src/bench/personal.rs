//! The break's preparation (issue 24): a virtual subject's T0 and T1 of the paper's
//! protocol recorded offline into a study database, then fitted, fine-tuned and gated as
//! `ar3n study run` does in the 120 s break, timed (the default settings unless given).

use anyhow::Context;
use ar3n_study::admin::{NewStudyRequest, create_study, enroll, find_study, open_existing};
use ar3n_study::offline::record::{begin_offline_run, write_trial};
use ar3n_study::offline::simulate::{self, Controllers};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct BreakFigures {
    /// The patient: a skilled one (strong correction, weak wind), whom the generalist helps
    /// more than needed, so that every stage runs (a fine-tune that finds nothing better
    /// than the generalist skips the gate).
    pub patient: &'static str,
    pub fitted_ticks: u64,
    pub fine_tune_steps: u64,
    pub wind_draws: usize,
    pub fit_s: f64,
    pub fine_tune_s: f64,
    pub gate_s: f64,
    pub total_s: f64,
    pub break_s: f64,
    pub decision: String,
}

pub fn run(
    cfg: &ar3n_core::Config,
    policy: &Path,
    settings: &ar3n_personal::Settings,
    out: &Path,
) -> anyhow::Result<BreakFigures> {
    let db = out.join("break.sqlite");
    let _ = std::fs::remove_file(&db);
    create_study(
        &db,
        &NewStudyRequest {
            name: "break",
            protocol: "paper",
            arms: "personalised",
            seed: Some(1),
            block_size: Some(1),
            created_unix_ms: 0,
        },
    )?;
    let mut store = open_existing(&db)?;
    let study = find_study(&store, None)?;
    enroll(&mut store, &study, "B01", 0)?;
    let mut model = cfg.clone();
    model.patient.lambda_n = 0.8;
    model.patient.lambda_w_min = 0.8;
    model.patient.lambda_w_max = 1.2;
    let mut s = ar3n_study::SubjectSession::prepare(&store, study.clone(), "B01", &model)?;
    let k = s
        .personalise_before()
        .context("the paper's protocol has an arm phase")?;
    let break_s = s.session.runs[k - 1].break_after_s;
    s.session.runs.truncate(k);
    let run = begin_offline_run(&mut store, "# ar3n bench\n", s.subject.key, 0)?;
    let mut controllers = Controllers::new(None)?;
    simulate::subject(&s.session, 0, &model, &mut controllers, 1, |rec| {
        write_trial(&mut store, run, 1, &s.session.runs[rec.run], &rec, 1)
    })?;
    let generalist = std::fs::read(policy)?;
    let p = ar3n_study::personal::Personaliser {
        generalist: &generalist,
        settings,
        cfg,
    };
    let t = std::time::Instant::now();
    let d = ar3n_study::personal::personalise_subject(&mut store, &study, &s.subject, k, &p, 0)?;
    let total_s = t.elapsed().as_secs_f64();
    let card: serde_json::Value = serde_json::from_str(&d.row.card_json)?;
    let fine_tune_s = card["fine_tune_s"].as_f64().unwrap_or(0.0);
    let gate_s = card["gate"]["wall_s"].as_f64().unwrap_or(0.0);
    let profile = d.profile.as_ref();
    Ok(BreakFigures {
        patient: "skilled: λ_N 0.8, λ_W [0.8, 1.2]",
        fitted_ticks: profile.map_or(0, |p| p.profile.ticks),
        fine_tune_steps: settings.sac.steps,
        wind_draws: profile.map_or(0, |p| p.profile.draws),
        fit_s: total_s - fine_tune_s - gate_s,
        fine_tune_s,
        gate_s,
        total_s,
        break_s,
        decision: match (&d.row.personalised, &d.row.reason) {
            (true, _) => "personalised".into(),
            (false, r) => format!("generalist: {}", r.as_deref().unwrap_or("")),
        },
    })
}
