//! Channels of our own rows (a setpoint, a state, the health counters) as JSON, with a JSON Schema
//! made from a sample row: Foxglove's plot panels and Python's `json` read them as they are, and
//! the field names are those of the CSV columns.

use foxglove::{Context, RawChannel, Schema};
use serde::Serialize;
use serde_json::{json, Map, Value};
use std::sync::Arc;

/// The JSON Schema of `sample`'s shape: a number, string or boolean per field, nested objects as
/// objects. One type per field: the JSON Schema readers of Foxglove and Lichtblick take a single
/// `type` string, and refuse the whole channel on a list of types (`["number", "null"]`). So each
/// channel's sample has every optional field set ([`has_null`] finds one that is not); a field
/// `null` in the sample is taken as a number, as our rows' optional scalars are.
pub fn schema_of(sample: &Value) -> Value {
    match sample {
        Value::Object(fields) => {
            let properties: Map<String, Value> = fields
                .iter()
                .map(|(k, v)| (k.clone(), schema_of(v)))
                .collect();
            json!({"type": "object", "properties": properties})
        }
        Value::Number(_) => json!({"type": "number"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Array(_) => json!({"type": "array"}),
        Value::Null => json!({"type": "number"}),
    }
}

/// The path of a `null` field in `sample`, if any: a field whose type [`schema_of`] must guess.
pub fn has_null(sample: &Value) -> Option<String> {
    match sample {
        Value::Null => Some(String::new()),
        Value::Object(fields) => fields.iter().find_map(|(k, v)| {
            has_null(v).map(|inner| {
                if inner.is_empty() {
                    k.clone()
                } else {
                    format!("{k}.{inner}")
                }
            })
        }),
        _ => None,
    }
}

/// The nominal rate a channel claims, in its advertisement's metadata (`rate_hz`, and `clock`,
/// whose seconds they are).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// At most this many messages per second of the flight's clock (the autopilot's, or the
    /// simulation's): decimated to it.
    Hz(f64),
    /// One message per row of the flight's log: every setpoint, every state.
    EveryRow,
    /// One message per change: an event, a log line.
    OnChange,
}

impl Rate {
    /// The advertisement's metadata for this rate.
    pub fn metadata(&self) -> Vec<(&'static str, String)> {
        match self {
            Rate::Hz(hz) => vec![("rate_hz", format!("{hz}")), ("clock", "flight".into())],
            Rate::EveryRow => vec![("rate", "every row".into())],
            Rate::OnChange => vec![("rate", "on change".into())],
        }
    }
}

/// A JSON channel.
pub struct JsonChannel {
    channel: Arc<RawChannel>,
}

impl JsonChannel {
    /// A channel on `topic` of rows shaped like `sample`, named `schema_name`.
    pub fn new<T: Serialize>(
        context: &Arc<Context>,
        topic: &str,
        schema_name: &str,
        sample: &T,
        rate: Rate,
    ) -> Result<Self, foxglove::FoxgloveError> {
        let sample = serde_json::to_value(sample).unwrap_or(Value::Null);
        let schema = serde_json::to_vec(&schema_of(&sample)).unwrap_or_default();
        let mut builder = context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(schema_name, "jsonschema", schema));
        for (key, value) in rate.metadata() {
            builder = builder.add_metadata(key, &value);
        }
        Ok(JsonChannel {
            channel: builder.build_raw()?,
        })
    }

    /// Whether a sink (a subscribed client, a file) takes this channel's messages.
    pub fn has_sinks(&self) -> bool {
        self.channel.has_sinks()
    }

    /// Publishes `row`, logged at `ns` (ns since the Unix epoch).
    pub fn log<T: Serialize>(&self, row: &T, ns: u64) {
        if let Ok(bytes) = serde_json::to_vec(row) {
            self.channel
                .log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(ns));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schema_names_every_field_with_its_type_and_lets_an_unset_one_be_null() {
        #[derive(Serialize)]
        struct Inner {
            x: f64,
        }
        #[derive(Serialize)]
        struct Row {
            t: f64,
            mode: &'static str,
            f_hat: Option<f64>,
            error: Inner,
            saturated: bool,
        }
        let sample = serde_json::to_value(Row {
            t: 1.0,
            mode: "engaged",
            f_hat: None,
            error: Inner { x: 0.5 },
            saturated: false,
        })
        .unwrap();
        let schema = schema_of(&sample);
        let p = &schema["properties"];
        assert_eq!(p["t"]["type"], "number");
        assert_eq!(p["mode"]["type"], "string");
        assert_eq!(p["saturated"]["type"], "boolean");
        assert_eq!(p["error"]["properties"]["x"]["type"], "number");
        assert_eq!(p["f_hat"]["type"], "number");
        assert_eq!(has_null(&sample).as_deref(), Some("f_hat"));
        assert_eq!(has_null(&json!({"a": {"b": 1.0}})), None);
        assert_eq!(has_null(&json!({"a": {"b": null}})).as_deref(), Some("a.b"));
        assert_eq!(p.as_object().unwrap().len(), 5);
    }

    #[test]
    fn a_decimated_channel_claims_its_rate_and_a_row_channel_says_it_has_every_row() {
        assert_eq!(
            Rate::Hz(25.0).metadata(),
            [
                ("rate_hz", "25".to_string()),
                ("clock", "flight".to_string())
            ]
        );
        assert_eq!(
            Rate::EveryRow.metadata(),
            [("rate", "every row".to_string())]
        );
    }
}
