//! The engine's parameters: the core's gains as MAVLink parameters of the bridge's own component
//! (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET, answered with PARAM_VALUE, and saved to the
//! tuning file), the notice that saved values fly instead of the config's, and the one parameter
//! the bridge reads from the autopilot: ArduPilot's GUID_OPTIONS, whose bit 3 makes
//! SET_ATTITUDE_TARGET's thrust a thrust.
//!
//! It owns what is left to tell about the tuning and where it is saved; the controller it tunes
//! is the control part's, lent for each message.

use super::super::config::BridgeConfig;
use super::super::engagement::Event;
use super::super::tuning;
use super::statustext;
use crate::wire::{dialect::*, MavMessage};
use slungload_core::CompliantController;
use std::path::PathBuf;

/// The parameter protocol's state.
#[derive(Debug)]
pub(super) struct Params {
    /// How many saved tuned values fly instead of the config's, until the operator is told.
    untold_tuned_values: Option<usize>,
    /// Where a tuned value is saved.
    tuning_file: Option<PathBuf>,
}

impl Params {
    /// For `config`, flying `controller`: the saved values that fly instead of the config's are
    /// each in the log now, and their number goes to the first autopilot heard.
    pub fn new(config: &BridgeConfig, controller: &CompliantController) -> Self {
        let tuned = tuning::differences(&config.controller, controller.config());
        for v in &tuned {
            tracing::warn!(
                file = %config.tuning_file.as_deref().unwrap_or(std::path::Path::new("-")).display(),
                "tuned value applied: {} = {} (config: {})",
                v.name,
                v.tuned,
                v.configured
            );
        }
        Self {
            untold_tuned_values: Some(tuned.len()).filter(|&n| n > 0),
            tuning_file: config.tuning_file.clone(),
        }
    }

    /// The notice, once, to the first autopilot heard (it forwards to the ground station): values
    /// saved in an earlier flight fly instead of the config's.
    pub fn applied_notice(&mut self) -> Option<MavMessage> {
        let count = self.untold_tuned_values.take()?;
        Some(statustext(
            MavSeverity::MAV_SEVERITY_NOTICE,
            &tuning::applied_text(count),
        ))
    }

    /// The parameter protocol on the bridge's own component, tuning `controller`; the answers go
    /// to `outbox`. Returns whether the message was one.
    pub fn handle(
        &self,
        message: &MavMessage,
        config: &BridgeConfig,
        controller: &mut CompliantController,
        outbox: &mut Vec<MavMessage>,
    ) -> bool {
        let ours = |system: u8, component: u8| {
            system == config.autopilot_system && component == config.component_id
        };
        match message {
            MavMessage::PARAM_REQUEST_LIST(r) if ours(r.target_system, r.target_component) => {
                for i in 0..tuning::PARAMS.len() {
                    outbox.push(param_value(controller, i));
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) if ours(r.target_system, r.target_component) => {
                let name = crate::wire::text(&r.param_id);
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    tuning::index_of(&name)
                };
                if let Some(i) = index.filter(|&i| i < tuning::PARAMS.len()) {
                    outbox.push(param_value(controller, i));
                }
            }
            MavMessage::PARAM_SET(p) if ours(p.target_system, p.target_component) => {
                let name = crate::wire::text(&p.param_id);
                let Some(i) = tuning::index_of(&name) else {
                    tracing::warn!("PARAM_SET of unknown parameter {name}");
                    return true;
                };
                let candidate = tuning::with(controller.config(), i, f64::from(p.param_value));
                match controller.retune(candidate) {
                    Ok(()) => {
                        tracing::info!("{name} = {} (tuned)", p.param_value);
                        self.save(controller);
                    }
                    Err(e) => {
                        tracing::warn!(
                            "{name} = {} refused: {e}; keeping the old value",
                            p.param_value
                        );
                        outbox.push(statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{name} refused: out of range"),
                        ));
                    }
                }
                // Either way, answer with the value in force.
                outbox.push(param_value(controller, i));
            }
            _ => return false,
        }
        true
    }

    /// Writes the tuning in force to the tuning file, where there is one.
    fn save(&self, controller: &CompliantController) {
        let Some(path) = &self.tuning_file else {
            return;
        };
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        if let Err(e) = std::fs::write(path, tuning::to_toml(controller.config())) {
            tracing::warn!(file = %path.display(), "could not write the tuning file: {e}");
        }
    }
}

/// PARAM_VALUE of parameter `index` as `controller` flies it.
fn param_value(controller: &CompliantController, index: usize) -> MavMessage {
    let (name, get, _) = tuning::PARAMS[index];
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: get(controller.config()) as f32,
        param_count: tuning::PARAMS.len() as u16,
        param_index: index as u16,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// The request for ArduPilot's GUID_OPTIONS.
pub(super) fn guid_options_request(config: &BridgeConfig) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: config.autopilot_system,
        target_component: config.autopilot_component,
        param_id: "GUID_OPTIONS".into(),
    })
}

/// The engagement machine's reading of the autopilot's PARAM_VALUE `p`, if it is GUID_OPTIONS.
pub(super) fn guid_options(p: &PARAM_VALUE_DATA) -> Option<Event> {
    if crate::wire::text(&p.param_id) != "GUID_OPTIONS" {
        return None;
    }
    let ok = (p.param_value as u32) & 8 != 0;
    let event = Event::GuidOptions {
        thrust_as_thrust: ok,
    };
    Some(event)
}

/// Says what GUID_OPTIONS `p` means for the bridge.
pub(super) fn say_guid_options(p: &PARAM_VALUE_DATA) {
    if (p.param_value as u32) & 8 != 0 {
        tracing::info!(
            "ArduPilot GUID_OPTIONS = {}: thrust as thrust",
            p.param_value
        );
    } else {
        tracing::error!("ArduPilot GUID_OPTIONS = {} lacks bit 3 (8): SET_ATTITUDE_TARGET thrust would be a climb rate. Refusing to fly; set GUID_OPTIONS 8.", p.param_value);
    }
}
