//! The fake device's eyes on the screen: subscribes to a system's trial topic and writes
//! each trial to stdout as its raw bytes, for the fake HDAPI library that started it.
//!
//! A process of its own because the library is loaded into the driver, which has its own
//! copy of iceoryx2: two copies in one process disagree about which nodes they own.

use ar3n_msg::{Trial, services};
use std::io::Write;

fn main() {
    let Some(name) = std::env::args().nth(1) else {
        eprintln!("usage: ar3n-fake-hd-feed INSTANCE");
        std::process::exit(2);
    };
    let instance = ar3n_msg::Instance::new(&name).expect("a valid instance name");
    let node = ar3n_msg::node(&instance, "fake-hd-patient").expect("a node");
    let sub = services::TRIAL.subscriber(&node).expect("the trial topic");
    let mut out = std::io::stdout().lock();
    loop {
        while let Ok(Some(t)) = sub.receive() {
            let t: &Trial = t.payload();
            // SAFETY: Trial is #[repr(C)] plain data (the wire type); read back the same way.
            let bytes = unsafe {
                std::slice::from_raw_parts((t as *const Trial).cast::<u8>(), size_of::<Trial>())
            };
            if out.write_all(bytes).and_then(|()| out.flush()).is_err() {
                return; // The library is gone.
            }
        }
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } == 1 {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}
