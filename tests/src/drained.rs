//! A child process whose output is read while it runs: a pipe nobody reads fills at 64 KiB
//! and blocks the child at its next write — and with it every process that shares its
//! stderr, as the daemons of `ar3n up` do. (A live study test timed out that way in CI when
//! a host stall made the daemons log.)

use std::io::Read;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

type Buf = Arc<Mutex<Vec<u8>>>;

pub struct Drained {
    child: Child,
    out: Buf,
    err: Buf,
    readers: Vec<JoinHandle<()>>,
}

fn reader(mut from: impl Read + Send + 'static, into: Buf) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut chunk = [0u8; 8192];
        while let Ok(n) = from.read(&mut chunk) {
            if n == 0 {
                break;
            }
            into.lock().unwrap().extend_from_slice(&chunk[..n]);
        }
    })
}

impl Drained {
    /// Starts `cmd` with its stdout and stderr piped and read on two threads.
    pub fn spawn(cmd: &mut Command) -> Drained {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the child starts");
        let (out, err) = (Buf::default(), Buf::default());
        let readers = vec![
            reader(child.stdout.take().unwrap(), out.clone()),
            reader(child.stderr.take().unwrap(), err.clone()),
        ];
        Drained {
            child,
            out,
            err,
            readers,
        }
    }

    /// What it printed so far, stdout then stderr.
    pub fn so_far(&self) -> String {
        let text = |b: &Buf| String::from_utf8_lossy(&b.lock().unwrap()).into_owned();
        format!("stdout:\n{}\nstderr:\n{}", text(&self.out), text(&self.err))
    }

    /// Polls `f` every 20 ms until it gives `Some`; panics with what the child printed if
    /// the child exits first or `secs` pass.
    pub fn wait_for<T>(&mut self, secs: f64, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
        let start = Instant::now();
        loop {
            if let Some(v) = f() {
                return v;
            }
            let exited: Option<ExitStatus> = self.child.try_wait().expect("try_wait");
            if let Some(status) = exited {
                panic!(
                    "the child ended ({status}) before {what}\n{}",
                    self.so_far()
                );
            }
            if start.elapsed().as_secs_f64() > secs {
                self.stop();
                panic!(
                    "timed out after {secs} s waiting for {what}\n{}",
                    self.so_far()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until it has printed `needle`, on stdout or stderr.
    pub fn wait_printed(&mut self, secs: f64, needle: &str) {
        let (out, err) = (self.out.clone(), self.err.clone());
        let has = |b: &Buf| String::from_utf8_lossy(&b.lock().unwrap()).contains(needle);
        self.wait_for(secs, &format!("`{needle}` printed"), || {
            (has(&out) || has(&err)).then_some(())
        });
    }

    /// Waits for it to end; its whole output.
    pub fn wait(mut self) -> Output {
        let status = self.child.wait().expect("wait");
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        let take = |b: &Buf| std::mem::take(&mut *b.lock().unwrap());
        Output {
            status,
            stdout: take(&self.out),
            stderr: take(&self.err),
        }
    }
}

impl Drained {
    /// SIGKILL: no chance to stop anything itself (its daemons go by their parent-death
    /// signal); its whole output.
    pub fn kill9(mut self) -> Output {
        let _ = self.child.kill();
        self.wait()
    }
}

impl Drained {
    /// SIGTERM, so that `ar3n up` stops its daemons; SIGKILL if it has not ended in 10 s
    /// ([`ar3n_system::process::stop`]).
    fn stop(&mut self) {
        ar3n_system::process::stop("the child", &mut self.child, Duration::from_secs(10));
    }
}

impl Drop for Drained {
    fn drop(&mut self) {
        self.stop();
    }
}
