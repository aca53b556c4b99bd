//! `ar3n policy`: activate and list policy files of a running instance.

use anyhow::Context;
use ar3n_msg::{Instance, services};
use ar3n_policy::{Limits, Policy};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Ask the running policy daemon to validate and activate FILE.
    Activate {
        file: PathBuf,
        #[arg(long, default_value = "main")]
        instance: String,
    },
    /// List the policy files in the daemon's directory, whether each validates, and which is active.
    List {
        #[arg(long, default_value = "main")]
        instance: String,
        /// The directory (default: the instance's `<run dir>/policies`).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Validate FILE as the daemon would, and print κ for each probe history.
    Check { file: PathBuf },
    /// Write a policy with seeded random weights (the paper's 25-32-32-32-1 network), for trying
    /// hot-swap and the tooling.
    Example {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Activate { file, instance } => activate(&file, &Instance::new(&instance)?),
        Command::List { instance, dir } => {
            let instance = Instance::new(&instance)?;
            list(
                &dir.unwrap_or_else(|| instance.run_dir().join("policies")),
                &instance,
            )
        }
        Command::Check { file } => {
            let mut p = Policy::load_file(&file, &Limits::default())?;
            println!(
                "{}: valid; id {:016x}, output {}, inference p99 {:.1} µs during validation",
                file.display(),
                p.id(),
                p.convention().as_str(),
                p.validation_p99_us()
            );
            for (k, v) in p.metadata() {
                println!("  metadata {k} = {v}");
            }
            for (name, h) in ar3n_policy::probes() {
                println!("  probe {name:<12} κ = {:.7}", p.gain(&h)?);
            }
            Ok(())
        }
        Command::Example { out, seed } => {
            let mlp = ar3n_policy::writer::seeded_mlp(
                &[25, 32, 32, 32, 1],
                seed,
                ar3n_policy::writer::Head::Kappa,
            );
            let bytes = mlp.to_onnx()?;
            ar3n_policy::write_file(&out, &bytes)
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "wrote {} ({:016x})",
                out.display(),
                ar3n_policy::policy_id(&bytes)
            );
            Ok(())
        }
    }
}

fn activate(file: &Path, instance: &Instance) -> anyhow::Result<()> {
    let (_, message) = request_activation(file, instance, Duration::from_secs(10))?;
    println!("{message}");
    Ok(())
}

pub use ar3n_daemon::request_activation;

fn list(dir: &Path, instance: &Instance) -> anyhow::Result<()> {
    let node = ar3n_msg::node(instance, &format!("cli-{}", std::process::id()))?;
    let sub = services::POLICY_STATE.subscriber(&node)?;
    std::thread::sleep(Duration::from_millis(300));
    let state = ar3n_msg::newest(&sub);
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the policy directory {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "onnx"))
        .collect();
    entries.sort();
    println!("policies in {}:", dir.display());
    for p in &entries {
        match ar3n_policy_daemon_load(p) {
            Ok(pol) => {
                let active = state.is_some_and(|s| s.active_id == pol.id());
                println!(
                    "  {} {:016x} {}  {}",
                    if active { "*" } else { " " },
                    pol.id(),
                    pol.convention().as_str(),
                    p.display()
                );
            }
            Err(e) => println!("  ! refused: {e}"),
        }
    }
    match state {
        Some(s) if s.active_id != 0 => {
            println!("active: {:016x} {}", s.active_id, s.active_path.as_str())
        }
        Some(_) => println!("active: none"),
        None => println!(
            "active: unknown (no policy daemon running on instance `{}`)",
            instance.name()
        ),
    }
    if let Some(s) = state.filter(|s| s.rejected > 0) {
        println!("last refusal: {}", s.last_error.as_str());
    }
    Ok(())
}

fn ar3n_policy_daemon_load(p: &Path) -> Result<Policy, ar3n_policy::PolicyError> {
    Policy::load_file(p, &Limits::default())
}
