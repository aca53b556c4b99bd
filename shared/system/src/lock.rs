//! One instance, one launcher: an exclusive lock on the instance's run directory.

use anyhow::{Context, bail};
use ar3n_msg::Instance;

/// Holds an exclusive lock on the instance's run directory for as long as it lives.
pub struct InstanceLock(#[allow(dead_code)] std::fs::File);

pub fn lock_instance(instance: &Instance) -> anyhow::Result<InstanceLock> {
    use std::os::fd::AsRawFd;
    let path = instance.run_dir().join("up.lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    // SAFETY: flock on an open descriptor.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        bail!(
            "instance `{}` is already running (its lock {} is held); stop it or choose another --instance",
            instance.name(),
            path.display()
        );
    }
    Ok(InstanceLock(f))
}
