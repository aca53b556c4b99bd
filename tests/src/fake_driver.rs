//! One fake vendor library and its driver, and the system tests every driver passes the same
//! way (tests/tests/touch.rs, dhd.rs): a session against the offline simulator, a hardware
//! fault zeroing the force within a period, the plane's spring, the dead-man rule, the
//! mapping of a held point, `ar3n up` not restarting a driver the operator must look at,
//! and `ar3n device check` on a library that is missing, not a library, or another's. Each
//! file keeps what only its device has.

use crate::device::{Commands, norm, states_until, wait_exit};
use crate::{System, bin};
use ar3n_msg::{DeviceState, DeviceStatus};

/// A driver and the fake library that stands in for its vendor's.
pub struct FakeDriver {
    /// `--device` and the configuration's section (`touch`, `dhd`).
    pub kind: &'static str,
    /// The environment variable the driver's loader reads the library's path from.
    pub library_env: &'static str,
    /// The fake library's file in the build directory.
    pub fake_library: &'static str,
    /// The fake's own variables: its scenario, its log, and (if it reads the driver's
    /// configuration itself) the configuration file.
    pub scenario_env: &'static str,
    pub log_env: &'static str,
    pub config_env: Option<&'static str>,
    /// What the fake logs when the driver switches force on.
    pub force_on: &'static str,
    /// What the fake logs when the driver closes the device.
    pub closed: &'static str,
}

impl FakeDriver {
    fn binary(&self) -> String {
        format!("ar3n-device-{}", self.kind)
    }

    /// A system whose device is this fake with `scenario`.
    pub fn system(&self, tag: &str, scenario: &str) -> System {
        let mut sys = System::new(tag);
        let log = self.log_path(&sys);
        sys.env = vec![
            (self.library_env.into(), self.library()),
            (
                self.scenario_env.into(),
                format!("instance={},{scenario}", sys.instance.name()),
            ),
            (self.log_env.into(), log.display().to_string()),
        ];
        sys
    }

    pub fn library(&self) -> String {
        bin(self.fake_library).display().to_string()
    }

    fn log_path(&self, sys: &System) -> std::path::PathBuf {
        sys.dir.path().join(format!("fake-{}.log", self.kind))
    }

    /// What the fake saw from inside the device.
    pub fn log(&self, sys: &System) -> String {
        std::fs::read_to_string(self.log_path(sys)).unwrap_or_default()
    }

    /// A configuration file in the system's directory (given to the fake too, if it reads
    /// the driver's configuration); its path.
    pub fn config(&self, sys: &mut System, text: &str) -> String {
        let cfg = sys.dir.path().join(format!("{}.toml", self.kind));
        std::fs::write(&cfg, text).unwrap();
        let cfg = cfg.display().to_string();
        if let Some(var) = self.config_env {
            sys.env.push((var.into(), cfg.clone()));
        }
        cfg
    }

    /// Starts the driver alone, with the configuration `text` (none if empty).
    pub fn start(&self, sys: &mut System, text: &str) {
        if text.is_empty() {
            sys.start("device", &self.binary(), &[]);
        } else {
            let cfg = self.config(sys, text);
            sys.start("device", &self.binary(), &["--config", &cfg]);
        }
    }

    /// `ar3n up --device KIND` over three trials (none, ER, a constant gain) matches the
    /// offline simulator; `ar3n up`'s stderr and the fake's log, for what the device says.
    pub fn session_matches_the_offline_simulator(&self) -> (String, String) {
        let _alone = crate::machine_alone();
        let sys = self.system(&format!("{}-up", self.kind), "");
        let (out, lines) = sys.up_whole(
            "seed = 4\n\
             [[trial]]\nname = \"baseline\"\nshapes = \"wave\"\nassistance = \"none\"\n\
             [[trial]]\nname = \"er\"\nshapes = \"wave\"\nassistance = \"er\"\n\
             [[trial]]\nname = \"constant\"\nshapes = \"wave\"\nassistance = \"const:0.5\"\n",
            &["--device", self.kind],
            8,
        );
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(
            out.status.success(),
            "ar3n up --device {} failed:\n{stderr}",
            self.kind
        );
        crate::assert_matches_offline(&lines, "wave", &["none", "er", "const:0.5"], 4);
        let log = self.log(&sys);
        for line in [self.force_on, self.closed] {
            assert!(
                log.contains(line),
                "the fake device saw no `{line}`:\n{log}"
            );
        }
        (stderr, log)
    }

    /// A fault struck 1 s in (`scenario@1.0`) while a force is commanded: zero force from
    /// the state that reports `bit` on, one frame later inside the device, the device
    /// closed, and exit code 3 (`ar3n up` and systemd's `RestartPreventExitStatus=3` do not
    /// restart it). The driver's log (which must name `named`) and the fake's, for the rest.
    pub fn fault_zeroes_the_force(
        &self,
        scenario: &str,
        named: &str,
        bit: DeviceStatus,
    ) -> (String, String) {
        let tag = scenario.split(['=', '@']).next_back().unwrap_or("x");
        let mut sys = self.system(&format!("{}-{tag}", self.kind), &format!("{scenario}@1.0"));
        let _commands = Commands::start(&sys, [1.0, 0.5]);
        self.start(&mut sys, "");
        let states = states_until(&sys, 30.0, "the fault in the state", |v| {
            v.iter().rev().take(20).any(|s| s.status().contains(bit))
        });
        wait_exit(&mut sys, 10.0);
        let pushed = states.iter().position(|s| norm(s.force) > 1.0);
        let faulted = states.iter().position(|s| s.status().contains(bit));
        let (Some(pushed), Some(faulted)) = (pushed, faulted) else {
            panic!(
                "{scenario}: no force before the fault or no fault state ({} states)",
                states.len()
            );
        };
        assert!(pushed < faulted);
        assert!(states[faulted].status().contains(DeviceStatus::FAULT));
        assert!(
            states[faulted..].iter().all(|s| s.force == [0.0; 2]),
            "{scenario}: force after the fault"
        );
        let log = self.log(&sys);
        assert!(
            log.contains("zero force 1 frames after the fault"),
            "{scenario}:\n{log}"
        );
        assert!(log.contains(self.closed), "{scenario}: {log}");
        let daemon = sys.log("device");
        assert!(
            daemon.contains(named) && daemon.contains("not restarted automatically"),
            "{daemon}"
        );
        assert_eq!(sys.exit_code("device"), Some(3), "{daemon}");
        assert!(!daemon.contains("panicked"), "{daemon}");
        (daemon, log)
    }

    /// The depth the pen settles at when the hand pushes it off the plane with 0.3 N.
    fn depth_under_drift(&self, tag: &str, text: &str) -> f64 {
        let mut sys = self.system(tag, "drift=0.3");
        // Zero commanded force: the plane's spring is the only force.
        let _commands = Commands::start(&sys, [0.0, 0.0]);
        self.start(&mut sys, text);
        let states = states_until(&sys, 30.0, "2 s of states", |v| {
            v.first()
                .is_some_and(|f| v.last().unwrap().t_ns > f.t_ns + 2_000_000_000)
        });
        states.last().expect("states").depth_cm
    }

    /// 0.3 N against the default 2 N/cm holds the pen 0.15 cm off the plane; without the
    /// spring the hand's drift carries it away (about 6 cm/s).
    pub fn plane_spring_holds_the_pen_on_the_plane(&self) {
        let held = self.depth_under_drift(&format!("{}-spring", self.kind), "");
        assert!(
            (held - 0.15).abs() < 0.03,
            "with the spring: depth {held} cm"
        );
        let free = self.depth_under_drift(
            &format!("{}-nospring", self.kind),
            &format!(
                "[{}.plane]\nstiffness_n_per_cm = 0\ndamping_n_s_per_cm = 0\n",
                self.kind
            ),
        );
        assert!(free > 5.0, "without the spring: depth {free} cm");
    }

    /// The forces the device applied with `buttons` held and the dead-man rule on the
    /// first button.
    fn dead_man_forces(&self, tag: &str, buttons: u32) -> Vec<DeviceState> {
        let mut sys = self.system(tag, &format!("buttons={buttons}"));
        let _commands = Commands::start(&sys, [1.0, 0.0]);
        self.start(
            &mut sys,
            &format!("[{}]\ndead_man_buttons = 1\n", self.kind),
        );
        // 100 states in a row whose command had not expired: a host stall between this
        // test's command publisher and the device expires it for a few frames.
        let fresh = |v: &[DeviceState]| {
            v.len() > 200
                && v[v.len() - 100..]
                    .iter()
                    .all(|s| !s.status().contains(DeviceStatus::COMMAND_EXPIRED))
        };
        let states = states_until(&sys, 30.0, "100 states with fresh commands", fresh);
        states[states.len() - 100..].to_vec()
    }

    pub fn dead_man_rule_withholds_force_until_a_button_is_held(&self) {
        let released = self.dead_man_forces(&format!("{}-deadman", self.kind), 0);
        assert!(
            released
                .iter()
                .all(|s| s.status().contains(DeviceStatus::DEAD_MAN) && s.force == [0.0; 2])
        );
        let held = self.dead_man_forces(&format!("{}-deadman-held", self.kind), 1);
        assert!(held.iter().all(
            |s| !s.status().contains(DeviceStatus::DEAD_MAN) && (s.force[0] - 1.0).abs() < 1e-9
        ));
    }

    /// The plane on the device's x–z, mirrored in x and depth, 0.2 cm per mm, origin at
    /// (10, -20, 30) mm: the pen held at (20, -15, 40) mm is at (-2, 2) cm, depth -1 cm,
    /// with no force (no servo: the command has expired). The system, for what else the
    /// device shows.
    pub fn known_device_points_land_where_the_mapping_puts_them(&self) -> System {
        let mut sys = self.system(&format!("{}-map", self.kind), "hold=20:-15:40,buttons=3");
        let k = self.kind;
        self.start(
            &mut sys,
            &format!(
                "[{k}]\nscale_cm_per_mm = 0.2\n[{k}.plane]\naxes = [\"x\", \"z\"]\n\
                 origin_mm = [10.0, -20.0, 30.0]\nmirror_x = true\nmirror_depth = true\n"
            ),
        );
        let states = states_until(&sys, 30.0, "10 states", |v| v.len() > 10);
        let s = states.last().expect("states");
        assert!(
            (s.position[0] + 2.0).abs() < 1e-9 && (s.position[1] - 2.0).abs() < 1e-9,
            "{s:?}"
        );
        assert!((s.depth_cm + 1.0).abs() < 1e-9, "{s:?}");
        assert_eq!(s.buttons, 3);
        assert!(s.status().contains(DeviceStatus::COMMAND_EXPIRED) && s.force == [0.0; 2]);
        sys
    }

    /// A fault 3 s into a session (`scenario`): `ar3n up` stops, saying the operator is
    /// needed, and force was switched on once only.
    pub fn ar3n_up_does_not_restart_a_driver_stopped_by_a_fault(&self, scenario: &str) {
        let sys = self.system(&format!("{}-up-fault", self.kind), scenario);
        let out = sys
            .up(
                // Repetitions: a trial a host stall cuts before the fault does not end the
                // session.
                "[[trial]]\nshapes = \"lissajous\"\nrepetitions = 5\nassistance = \"const:0.5\"\n",
                &["--device", self.kind],
            )
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{stderr}");
        assert!(
            stderr.contains("stopped on a fault that needs the operator"),
            "{stderr}"
        );
        let log = self.log(&sys);
        assert_eq!(
            log.matches(self.force_on).count(),
            1,
            "force came back:\n{log}"
        );
        assert!(log.contains("zero force 1 frames after the fault"), "{log}");
    }

    /// `ar3n device check --device KIND --seconds 1` with `env` (the library's variable
    /// removed unless `env` sets it): (success, stdout, stderr).
    pub fn check(&self, env: &[(&str, &str)]) -> (bool, String, String) {
        crate::device::check(self.kind, self.library_env, env)
    }

    /// `ar3n device check` on the fake of `scenario`, what it printed and the fake's log.
    pub fn check_on_the_fake(&self, tag: &str, scenario: &str) -> (bool, String, String, String) {
        let sys = self.system(tag, scenario);
        let env: Vec<(&str, &str)> = sys
            .env
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        let (ok, stdout, stderr) = self.check(&env);
        (ok, stdout, stderr, self.log(&sys))
    }

    /// A library that is missing, is not a library, or lacks the vendor's `symbol` (the
    /// system's libm, and each of `others`): `ar3n device check` fails, naming the file,
    /// what is wrong (`not_found` for the missing one) and `hint`, without a panic.
    pub fn unusable_libraries_are_named_with_what_to_install(
        &self,
        hint: &str,
        not_found: &str,
        symbol: &str,
        others: &[String],
    ) {
        let scratch = crate::Scratch::new(&format!("{}-libs", self.kind));
        let text = scratch.path().join("libvendor.so");
        std::fs::write(&text, "not a library").unwrap();
        let missing = scratch.path().join("nowhere/libvendor.so");
        let libm = [
            "/lib/x86_64-linux-gnu/libm.so.6",
            "/usr/lib/x86_64-linux-gnu/libm.so.6",
        ]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists())
        .expect("libm is on the machine");
        let lacks = format!("has no `{symbol}`");
        let mut cases = vec![
            (missing.display().to_string(), format!("{not_found} (tried")),
            (text.display().to_string(), "does not load".to_owned()),
            (libm.to_owned(), lacks.clone()),
        ];
        cases.extend(others.iter().map(|o| (o.clone(), lacks.clone())));
        for (lib, says) in cases {
            let (ok, _, stderr) = self.check(&[(self.library_env, &lib)]);
            assert!(!ok, "{lib}");
            assert!(
                stderr.contains(&says) && stderr.contains(&lib) && stderr.contains(hint),
                "{lib}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{stderr}");
        }
    }

    /// Nothing installed (CI machines have no vendor library): the names searched, `hint`
    /// and the documentation.
    pub fn nothing_installed_names_what_was_searched(
        &self,
        not_found: &str,
        name: &str,
        hint: &str,
    ) {
        let (ok, _, stderr) = self.check(&[]);
        assert!(!ok);
        assert!(
            stderr.contains(not_found)
                && stderr.contains(name)
                && stderr.contains(hint)
                && stderr.contains("docs/devices.md"),
            "{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}
