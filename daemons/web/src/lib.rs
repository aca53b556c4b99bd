//! `ar3n-web`: the patient display (`/patient`) and the operator console (`/console`),
//! served by axum on a single-threaded tokio runtime, fed by one bridge thread that reads
//! the system's topics as an ordinary subscriber ([`bridge`]). Pages and scripts are
//! compiled in: the daemon is one file, and no build step is needed to serve them.

pub mod access;
pub mod bridge;
mod console;
mod http;
mod session_policy;
pub mod view;

use anyhow::Context;
use ar3n_daemon::{CommonArgs, Started};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-web",
    version,
    about = "The patient display and the operator console, in the browser"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Address to serve on (default: the configuration's `web.listen`); port 0 picks a
    /// free port, written to `<run dir>/web.addr`.
    #[arg(long)]
    pub listen: Option<String>,
    /// The study database the console lists studies and subjects from (the recorder's).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// The directory of policy files the console lists (default: the configuration's
    /// `web.policies_dir`).
    #[arg(long)]
    pub policies: Option<PathBuf>,
}

/// The file `ar3n-web` writes its address to, in the run directory.
pub const ADDR_FILE: &str = "web.addr";

/// A compiled-in page or script: (content type, body); an empty body if there is none.
pub fn static_asset(name: &str) -> (&'static str, &'static str) {
    const HTML: &str = "text/html; charset=utf-8";
    const JS: &str = "text/javascript; charset=utf-8";
    const CSS: &str = "text/css; charset=utf-8";
    match name {
        "patient.html" => (HTML, include_str!("../assets/patient.html")),
        "console.html" => (HTML, include_str!("../assets/console.html")),
        "login.html" => (HTML, include_str!("../assets/login.html")),
        "common.js" => (JS, include_str!("../assets/common.js")),
        "patient.js" => (JS, include_str!("../assets/patient.js")),
        "console.js" => (JS, include_str!("../assets/console.js")),
        "style.css" => (CSS, include_str!("../assets/style.css")),
        "uPlot.iife.min.js" => (JS, include_str!("../assets/vendor/uplot/uPlot.iife.min.js")),
        "uPlot.min.css" => (CSS, include_str!("../assets/vendor/uplot/uPlot.min.css")),
        _ => ("text/plain", ""),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    ar3n_daemon::be_nice("web console");
    let mut web = s.cfg.web.clone();
    if let Some(l) = &args.listen {
        web.listen = l.clone();
    }
    web.validate("--listen")?;
    let addr = web.listen_addr("--listen")?;
    let shared = bridge::Shared::new();
    let (tx, rx) = std::sync::mpsc::channel();
    let bridge = bridge::Bridge {
        instance: s.instance.clone(),
        shared: shared.clone(),
        commands: rx,
        signals: s.signals.clone(),
        heartbeat: s.heartbeat.clone(),
    };
    let settings = match web.personalisation.as_str() {
        "" => ar3n_personal::Settings::default(),
        f => ar3n_personal::Settings::load(Some(std::path::Path::new(f))).with_context(|| {
            format!("web.personalisation = \"{f}\" (the console's personalisation settings)")
        })?,
    };
    let bridge = std::thread::Builder::new()
        .name("web-bridge".into())
        .spawn(move || bridge.run())?;
    let (plans_tx, plans) = std::sync::mpsc::channel();
    let console = console::Console {
        db: args.db.clone(),
        run_dir: s.instance.run_dir().to_path_buf(),
        policies_dir: args
            .policies
            .clone()
            .unwrap_or_else(|| PathBuf::from(&web.policies_dir)),
        cfg: s.cfg.clone(),
        instance: s.instance.clone(),
        settings: Arc::new(settings),
    };
    {
        let (shared, instance, signals) = (shared.clone(), s.instance.clone(), s.signals.clone());
        let console = console.clone();
        let again: session_policy::BreakAgain =
            Box::new(move |p, left| console.break_again(p, left));
        std::thread::Builder::new()
            .name("session-policy".into())
            .spawn(move || session_policy::keep(shared, instance, plans, signals, again))?;
    }
    let app = Arc::new(http::App {
        shared,
        commands: std::sync::Mutex::new(tx),
        access: access::Access::new(&web.token),
        console,
        plans: std::sync::Mutex::new(plans_tx),
        signals: s.signals.clone(),
        starting: Default::default(),
    });
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let signals = s.signals.clone();
    let run_dir = s.instance.run_dir().to_path_buf();
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| {
            format!("cannot listen on {addr}: is another console running there? choose another with web.listen or --listen")
        })?;
        let bound = listener.local_addr()?;
        std::fs::write(run_dir.join(ADDR_FILE), format!("{bound}\n"))?;
        ar3n_rt::notify_ready("web ready");
        tracing::info!(
            "console at http://{bound}/console, patient display at http://{bound}/patient{}",
            if app.access.token_required() { " (token required)" } else { "" }
        );
        axum::serve(listener, http::router(app))
            .with_graceful_shutdown(async move {
                while !signals.stop_requested() {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            })
            .await?;
        anyhow::Ok(())
    })?;
    ar3n_rt::notify_stopping();
    match bridge.join() {
        Ok(r) => r,
        Err(_) => anyhow::bail!("the bridge thread panicked"),
    }
}
