//! `slungload fuzz`: the bridge's whole intake under bad input. A mutation fuzzer over recorded
//! real traffic (cargo-fuzz needs a nightly toolchain that CI does not have; this runs on stable,
//! deterministically, in the test suite too).
//!
//! Each input is one of:
//! - **traffic**: a window of datagrams from a recorded SITL flight ([`corpus`]), mutated
//!   ([`mutate`]), fed through [`wire::decode`] into a fresh [`Engine`] with the recorded wall
//!   times, with its periodic `tick` every 2 ms in between;
//! - **config**: a mutated `px4.toml`, `sitl.toml` or `paper.toml`, parsed; one that parses is then
//!   used: a bridge config or a scenario flies a traffic window, a SITL config steps its vehicle.
//!
//! Every message the engine sends is checked ([`oracle`]), every input runs under `catch_unwind`.
//! Input `i` of seed `s` is the same on every run: `--seed s --first i --inputs 1` replays it.

pub mod corpus;
pub mod mutate;
pub mod oracle;

use crate::bridge::{BridgeConfig, Engine};
use crate::scenario::Scenario;
use crate::sitl_server::{vehicle::SimVehicle, SitlConfig};
use crate::wire;
use corpus::Recording;
use mavlink::Message;
use mutate::Mutation;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use slungload_core::CompliantController;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::time::Instant;

const PX4_TOML: &str = include_str!("../../config/px4.toml");
const SITL_TOML: &str = include_str!("../../config/sitl.toml");
const PAPER_TOML: &str = include_str!("../../config/paper.toml");

/// The engine's periodic work runs this often: denser than the service's (`TICK_PERIOD`, 10 ms of
/// autopilot time), so that every tick the service could make is among those made here.
const TICK_S: f64 = 0.002;

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Inputs to run.
    pub inputs: u64,
    /// The seed of the whole run.
    pub seed: u64,
    /// Index of the first input (to replay one).
    pub first: u64,
    /// Where to write the inputs of findings (`None`: nowhere).
    pub artifacts: Option<PathBuf>,
}

/// A panic or a bad output, and how to replay it.
#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    /// The input's index (replay with `--first INDEX --inputs 1`).
    pub index: u64,
    /// `panic`, `bad setpoint` or `bad output`.
    pub kind: String,
    /// The panic's message or the message sent.
    pub detail: String,
    /// The input, when written out.
    pub artifact: Option<String>,
}

/// The engine's counters summed over all inputs.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EngineTotals {
    /// Inputs in which the autopilot engaged the bridge.
    pub inputs_engaged: u64,
    /// Control steps run.
    pub control_steps: u64,
    /// SET_ATTITUDE_TARGET sent.
    pub setpoints_sent: u64,
    /// Of which holds.
    pub hold_setpoints: u64,
    /// States refused.
    pub rejected_states: u64,
    /// Steps refused (by the core or by the last guard).
    pub rejected_steps: u64,
    /// Messages from strangers.
    pub foreign_messages: u64,
    /// Times the autopilot took control back.
    pub disengagements: u64,
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FuzzReport {
    /// The run's seed.
    pub seed: u64,
    /// Inputs run.
    pub inputs: u64,
    /// Of which traffic windows.
    pub traffic_inputs: u64,
    /// Of which config texts.
    pub config_inputs: u64,
    /// Wall time, s.
    pub elapsed_s: f64,
    /// Inputs that panicked.
    pub panics: u64,
    /// SET_ATTITUDE_TARGET that broke a rule of [`oracle::check`].
    pub bad_setpoints: u64,
    /// Other messages with non-finite values.
    pub bad_other_messages: u64,
    /// SET_ATTITUDE_TARGET checked.
    pub setpoints_checked: u64,
    /// Messages the engine sent, all checked.
    pub messages_out: u64,
    /// Datagrams fed to the parser.
    pub datagrams: u64,
    /// Frames that parsed and went to the engine.
    pub frames: u64,
    /// Frames with a valid CRC that did not parse.
    pub malformed_frames: u64,
    /// Bytes that were no frame.
    pub garbage_bytes: u64,
    /// Frames that reached the engine, by message.
    pub reached_engine: BTreeMap<String, u64>,
    /// Mutations applied, by kind.
    pub mutations: BTreeMap<String, u64>,
    /// Setpoints sent, by the mode logged with them.
    pub setpoint_modes: BTreeMap<String, u64>,
    /// Config texts, by file and outcome.
    pub configs: BTreeMap<String, u64>,
    /// The engines' counters.
    pub engine: EngineTotals,
    /// The first findings (at most 20).
    pub findings: Vec<Finding>,
}

impl FuzzReport {
    /// Whether nothing was found.
    pub fn clean(&self) -> bool {
        self.panics == 0 && self.bad_setpoints == 0 && self.bad_other_messages == 0
    }

    fn count(map: &mut BTreeMap<String, u64>, key: &str) {
        *map.entry(key.to_string()).or_default() += 1;
    }
}

/// Why the fuzzer could not start.
#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    /// The corpus did not load.
    #[error(transparent)]
    Corpus(#[from] corpus::CorpusError),
    /// The built-in scenario or its controller did not load.
    #[error("built-in setup: {0}")]
    Setup(String),
}

/// Which config text an input mutates.
#[derive(Debug, Clone, Copy)]
enum ConfigKind {
    Bridge,
    Sitl,
    Scenario,
}

impl ConfigKind {
    fn name(self) -> &'static str {
        match self {
            ConfigKind::Bridge => "px4.toml",
            ConfigKind::Sitl => "sitl.toml",
            ConfigKind::Scenario => "paper.toml",
        }
    }
}

/// One input, as built from its seed.
#[derive(Debug, Clone, Default)]
struct Case {
    /// The mutated config text, if a config input.
    config: Option<(&'static str, String)>,
    /// Datagrams and their arrival times.
    datagrams: Vec<corpus::Datagram>,
}

thread_local! {
    /// While this thread runs an input, a panic's message lands here instead of on stderr.
    static CAUGHT: RefCell<Option<Option<String>>> = const { RefCell::new(None) };
}

/// Installs, once per process, a panic hook that keeps the message of a panic in an input (for the
/// report) and passes every other panic to the hook that was there before.
fn catch_panics_quietly() {
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    INSTALLED.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let caught = CAUGHT.with(|c| match c.borrow_mut().as_mut() {
                Some(slot) => {
                    *slot = Some(info.to_string());
                    true
                }
                None => false,
            });
            if !caught {
                previous(info);
            }
        }));
    });
}

/// The fuzzer: the corpus and the unmutated setup.
pub struct Fuzzer {
    recordings: Vec<Recording>,
    config: BridgeConfig,
    scenario: Scenario,
    controller: CompliantController,
}

impl Fuzzer {
    /// A fuzzer over `recordings` (at least one datagram among them), with the built-in configs.
    pub fn new(recordings: Vec<Recording>) -> Result<Self, FuzzError> {
        if recordings.iter().all(|r| r.datagrams.is_empty()) {
            return Err(FuzzError::Setup("the corpus holds no datagram".into()));
        }
        let scenario = Scenario::parse(PAPER_TOML, "paper.toml")
            .map_err(|e| FuzzError::Setup(e.to_string()))?;
        let config = Self::contained(
            BridgeConfig::parse(PX4_TOML, "px4.toml")
                .map_err(|e| FuzzError::Setup(e.to_string()))?,
        );
        let controller = CompliantController::new(config.controller)
            .map_err(|e| FuzzError::Setup(e.to_string()))?;
        Ok(Fuzzer {
            recordings: recordings
                .into_iter()
                .filter(|r| !r.datagrams.is_empty())
                .collect(),
            config,
            scenario,
            controller,
        })
    }

    /// The config with nothing that reaches the disk: the engine writes a tuning file on PARAM_SET.
    /// Logs stay on (the engine only makes rows; they are counted, not written).
    fn contained(mut config: BridgeConfig) -> BridgeConfig {
        config.tuning_file = None;
        config.log_dir = Some(PathBuf::from("unused"));
        config
    }

    /// Runs `options.inputs` inputs; `progress` is called every `progress_every` inputs.
    pub fn run(
        &self,
        options: &Options,
        progress_every: u64,
        mut progress: impl FnMut(&FuzzReport),
    ) -> FuzzReport {
        let mut report = FuzzReport {
            seed: options.seed,
            ..Default::default()
        };
        let started = Instant::now();
        catch_panics_quietly();
        // The engine warns on much of what it is fed; here that is the point, not news.
        tracing::subscriber::with_default(tracing::subscriber::NoSubscriber::default(), || {
            for index in options.first..options.first + options.inputs {
                self.run_input(options, index, &mut report);
                report.inputs += 1;
                if progress_every > 0 && report.inputs.is_multiple_of(progress_every) {
                    report.elapsed_s = started.elapsed().as_secs_f64();
                    progress(&report);
                }
            }
        });
        report.elapsed_s = started.elapsed().as_secs_f64();
        report
    }

    fn run_input(&self, options: &Options, index: u64, report: &mut FuzzReport) {
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
        rng.set_stream(index);
        CAUGHT.with(|c| *c.borrow_mut() = Some(None));
        let mut case = Case::default();
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| {
            self.build_and_run(&mut rng, &mut case, report)
        }));
        let panic = CAUGHT.with(|c| c.borrow_mut().take()).flatten(); // and stop catching
        let finding = match outcome {
            Ok(Ok(())) => None,
            Ok(Err(violation)) => Some(match violation {
                oracle::Violation::Setpoint(s) => {
                    report.bad_setpoints += 1;
                    ("bad setpoint", s)
                }
                oracle::Violation::Other(s) => {
                    report.bad_other_messages += 1;
                    ("bad output", s)
                }
            }),
            Err(_) => {
                report.panics += 1;
                Some(("panic", panic.unwrap_or_else(|| "panic".into())))
            }
        };
        if let Some((kind, detail)) = finding {
            if report.findings.len() < 20 {
                let artifact = options
                    .artifacts
                    .as_ref()
                    .and_then(|dir| save_artifact(dir, options.seed, index, &case));
                report.findings.push(Finding {
                    index,
                    kind: kind.into(),
                    detail,
                    artifact,
                });
            }
        }
    }

    /// Builds input `case` from `rng` and runs it; the case is kept for the artifact.
    fn build_and_run(
        &self,
        rng: &mut ChaCha8Rng,
        case: &mut Case,
        report: &mut FuzzReport,
    ) -> Result<(), oracle::Violation> {
        if rng.gen_ratio(1, 16) {
            report.config_inputs += 1;
            let kind = *[ConfigKind::Bridge, ConfigKind::Sitl, ConfigKind::Scenario]
                .choose(rng)
                .expect("not empty");
            let seed_text = match kind {
                ConfigKind::Bridge => PX4_TOML,
                ConfigKind::Sitl => SITL_TOML,
                ConfigKind::Scenario => PAPER_TOML,
            };
            let text = mutate::mutate_config(seed_text, rng);
            case.config = Some((kind.name(), text.clone()));
            self.run_config(kind, &text, rng, case, report)
        } else {
            report.traffic_inputs += 1;
            case.datagrams = self.window(rng, report);
            self.fly(
                Engine::new(self.config.clone(), self.controller.clone()),
                &case.datagrams,
                report,
            )
        }
    }

    fn run_config(
        &self,
        kind: ConfigKind,
        text: &str,
        rng: &mut ChaCha8Rng,
        case: &mut Case,
        report: &mut FuzzReport,
    ) -> Result<(), oracle::Violation> {
        let outcome = |ok: bool| format!("{} {}", kind.name(), if ok { "used" } else { "refused" });
        match kind {
            ConfigKind::Bridge => {
                // The controller as the service builds it (checks included).
                let parsed = BridgeConfig::parse(text, "fuzz").ok().and_then(|c| {
                    let config = Self::contained(c);
                    Some((crate::bridge::tuned_controller(&config).ok()?, config))
                });
                FuzzReport::count(&mut report.configs, &outcome(parsed.is_some()));
                let Some((controller, config)) = parsed else {
                    return Ok(());
                };
                case.datagrams = self.window(rng, report);
                self.fly(Engine::new(config, controller), &case.datagrams, report)
            }
            ConfigKind::Scenario => {
                // The controller as the service builds it (checks included).
                let parsed = Scenario::parse(text, "fuzz").ok().and_then(|s| {
                    let config = BridgeConfig {
                        controller: s.controller,
                        ..self.config.clone()
                    };
                    Some((crate::bridge::tuned_controller(&config).ok()?, config))
                });
                FuzzReport::count(&mut report.configs, &outcome(parsed.is_some()));
                let Some((controller, config)) = parsed else {
                    return Ok(());
                };
                case.datagrams = self.window(rng, report);
                let engine = Engine::new(config, controller);
                self.fly(engine, &case.datagrams, report)
            }
            ConfigKind::Sitl => {
                let parsed = SitlConfig::parse(text, "fuzz");
                FuzzReport::count(&mut report.configs, &outcome(parsed.is_ok()));
                if let Ok(config) = parsed {
                    let mut vehicle = SimVehicle::new(&config, &self.scenario);
                    for _ in 0..100 {
                        vehicle.step();
                    }
                    let _ = vehicle.measured_vehicle();
                    let _ = vehicle.measured_load();
                }
                Ok(())
            }
        }
    }

    /// A window of recorded traffic, mutated: some windows clean, most lightly, some heavily.
    fn window(&self, rng: &mut ChaCha8Rng, report: &mut FuzzReport) -> Vec<corpus::Datagram> {
        let recording = self.recordings.choose(rng).expect("not empty");
        let all = &recording.datagrams;
        let len = rng.gen_range(8..=96).min(all.len());
        let start = if rng.gen_bool(0.1) {
            0 // the boot: discovery, stream requests, the first states
        } else {
            rng.gen_range(0..=all.len() - len)
        };
        let mut window = all[start..start + len].to_vec();
        let own = self.config.component_id;
        let rate = *[0.0, 0.02, 0.1, 0.3, 1.0].choose(rng).expect("not empty");
        let mut count = |m: Mutation| FuzzReport::count(&mut report.mutations, m.name());
        for datagram in &mut window {
            if rng.gen_bool(rate) {
                for _ in 0..rng.gen_range(1..=3) {
                    let other = &all[rng.gen_range(0..all.len())].bytes;
                    count(mutate::mutate_datagram(
                        &mut datagram.bytes,
                        other,
                        rng,
                        own,
                    ));
                }
            }
        }
        // Sequence faults: a lossy, duplicating, reordering link, and a companion that stalls.
        let faults = if rate == 0.0 { 0 } else { rng.gen_range(0..=4) };
        for _ in 0..faults {
            let i = rng.gen_range(0..window.len());
            let what = *[
                Mutation::Duplicate,
                Mutation::Reorder,
                Mutation::Replay,
                Mutation::Drop,
                Mutation::WallJump,
                Mutation::Inject,
                Mutation::Inject,
            ]
            .choose(rng)
            .expect("not empty");
            match what {
                Mutation::Duplicate => window.insert(i, window[i].clone()),
                Mutation::Reorder if i + 1 < window.len() => {
                    let next = window[i + 1].bytes.clone();
                    window[i + 1].bytes = std::mem::replace(&mut window[i].bytes, next);
                }
                Mutation::Replay => {
                    let bytes = all[rng.gen_range(0..=start)].bytes.clone();
                    window.insert(
                        i,
                        corpus::Datagram {
                            wall_us: window[i].wall_us,
                            bytes,
                        },
                    );
                }
                Mutation::Drop if window.len() > 1 => {
                    window.remove(i);
                }
                Mutation::WallJump => {
                    let jump_us = *[50_000u32, 300_000, 3_000_000, 100_000_000]
                        .choose(rng)
                        .expect("not empty");
                    for d in &mut window[i..] {
                        d.wall_us = d.wall_us.saturating_add(jump_us);
                    }
                }
                Mutation::Inject => {
                    let bytes = mutate::injected_datagram(rng, own);
                    window.insert(
                        i,
                        corpus::Datagram {
                            wall_us: window[i].wall_us,
                            bytes,
                        },
                    );
                }
                _ => continue,
            }
            count(what);
        }
        window
    }

    /// Raw bytes as a sequence of datagrams, for a coverage-guided fuzzer (cargo-fuzz): each is a
    /// byte of milliseconds since the last, a byte of length, and that many bytes.
    pub fn datagrams_of(mut data: &[u8]) -> Vec<corpus::Datagram> {
        let mut out = Vec::new();
        let mut wall_us = 0u32;
        while let [gap_ms, len, rest @ ..] = data {
            let n = usize::from(*len).min(rest.len());
            wall_us = wall_us.saturating_add(u32::from(*gap_ms) * 1000);
            out.push(corpus::Datagram {
                wall_us,
                bytes: rest[..n].to_vec(),
            });
            data = &rest[n..];
        }
        out
    }

    /// Feeds `datagrams` to a fresh engine with the built-in configs and checks what it sends.
    pub fn check(&self, datagrams: &[corpus::Datagram]) -> Result<(), oracle::Violation> {
        let engine = Engine::new(self.config.clone(), self.controller.clone());
        self.fly(engine, datagrams, &mut FuzzReport::default())
    }

    /// Feeds `datagrams` to `engine` as the service would, checking everything it sends.
    fn fly(
        &self,
        mut engine: Engine,
        datagrams: &[corpus::Datagram],
        report: &mut FuzzReport,
    ) -> Result<(), oracle::Violation> {
        let config = engine.config().clone();
        let mut last_tick: Option<f64> = None;
        for d in datagrams {
            let wall = f64::from(d.wall_us) * 1e-6;
            // The periodic work between datagrams (a stall skips missed ticks, as the service's
            // loop does).
            let mut t = last_tick.map_or(wall, |t| (t + TICK_S).max(wall - 50.0 * TICK_S));
            while t <= wall {
                engine.tick(t);
                drain(&mut engine, &config, report)?;
                last_tick = Some(t);
                t += TICK_S;
            }
            report.datagrams += 1;
            let decoded = wire::decode(&d.bytes);
            report.malformed_frames += decoded.malformed as u64;
            report.garbage_bytes += decoded.garbage_bytes as u64;
            for frame in decoded.frames {
                report.frames += 1;
                FuzzReport::count(&mut report.reached_engine, frame.message.message_name());
                engine.receive(frame, wall);
                drain(&mut engine, &config, report)?;
            }
        }
        let r = engine.report();
        let e = &mut report.engine;
        e.inputs_engaged += u64::from(r.engaged_once);
        e.control_steps += r.control_steps;
        e.setpoints_sent += r.setpoints_sent;
        e.hold_setpoints += r.hold_setpoints;
        e.rejected_states += r.rejected_states;
        e.rejected_steps += r.rejected_steps;
        e.foreign_messages += r.foreign_messages;
        e.disengagements += r.disengagements;
        Ok(())
    }
}

/// Checks and counts what the engine sent and logged since the last call.
fn drain(
    engine: &mut Engine,
    config: &BridgeConfig,
    report: &mut FuzzReport,
) -> Result<(), oracle::Violation> {
    let mut out = engine.take_outbox();
    out.extend(engine.take_tracker_outbox());
    out.extend(engine.take_replies());
    for (_, message) in out {
        report.messages_out += 1;
        if matches!(message, wire::MavMessage::SET_ATTITUDE_TARGET(_)) {
            report.setpoints_checked += 1;
        }
        oracle::check(&message, config)?;
    }
    for line in engine.take_logs() {
        if let crate::bridge::engine::LogLine::Setpoint(row) = line {
            FuzzReport::count(&mut report.setpoint_modes, &row.mode);
        }
    }
    Ok(())
}

/// Writes a finding's input under `dir`; returns the file written.
fn save_artifact(dir: &std::path::Path, seed: u64, index: u64, case: &Case) -> Option<String> {
    std::fs::create_dir_all(dir).ok()?;
    let stem = dir.join(format!("finding-{seed}-{index}"));
    if let Some((name, text)) = &case.config {
        let path = stem.with_extension(name.replace('.', "-") + ".toml");
        std::fs::write(&path, text).ok()?;
    }
    let path = stem.with_extension(corpus::EXTENSION);
    Recording {
        name: String::new(),
        datagrams: case.datagrams.clone(),
    }
    .save(&path)
    .ok()?;
    Some(path.display().to_string())
}
