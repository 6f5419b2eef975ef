//! Which plugin to load for a kind, as a bundle manifest states it (Nav2-style: one plugin per
//! kind, picked by id, with its own configuration).

use crate::PluginError;
use aeronav_plugin_abi::PluginKind;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The plugin to load for one kind.
///
/// In a bundle manifest this is the object under `"plugins": {"<kind>": {...}}`; there `kind` may
/// be left out because the key says it (see [`PluginSpec::from_manifest_entry`]).
///
/// ```json
/// "plugins": {
///   "map_builder": {"id": "aeronav.hstf", "sha256": "…", "config": {"meters_per_pixel": 1.0}},
///   "decision":    {"id": "aeronav.pnaq", "library": "libaeronav_pnaq.so", "config": {}}
/// }
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginSpec {
    pub kind: PluginKind,
    /// The plugin's descriptor id, e.g. `"aeronav.hstf"`.
    pub id: String,
    /// File name (or path relative to a search directory, without `..`) of the library. When
    /// absent, every library in the search path is examined, in order, for one with this kind and id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub library: Option<String>,
    /// Expected sha256 of the library file (64 hex digits). When given, the file is hashed before
    /// it is loaded and a mismatch is refused; without `library`, only files with this hash are
    /// ever loaded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
    /// Passed to the plugin's `create` as JSON.
    #[serde(default)]
    pub config: Value,
}

fn kind_of(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

impl PluginSpec {
    pub fn new(kind: PluginKind, id: impl Into<String>) -> PluginSpec {
        PluginSpec {
            kind,
            id: id.into(),
            library: None,
            sha256: None,
            config: Value::Null,
        }
    }

    /// Reads one entry of a manifest's `plugins` table: `kind_key` is the table key (a kind name),
    /// `entry` the object under it. Errors name the field as `plugins.<kind>.<field>`.
    pub fn from_manifest_entry(kind_key: &str, entry: &Value) -> Result<PluginSpec, PluginError> {
        let field = |f: &str| format!("plugins.{kind_key}.{f}");
        let spec_err = |f: String, message: String| PluginError::Spec { field: f, message };
        let kind = PluginKind::from_name(kind_key).ok_or_else(|| {
            spec_err(
                format!("plugins.{kind_key}"),
                format!(
                    "unknown plugin kind; known kinds: {}",
                    PluginKind::ALL.map(|k| k.name()).join(", ")
                ),
            )
        })?;
        let Value::Object(map) = entry else {
            return Err(spec_err(
                format!("plugins.{kind_key}"),
                format!("expected an object, found {}", kind_of(entry)),
            ));
        };
        for key in map.keys() {
            if !["kind", "id", "library", "sha256", "config"].contains(&key.as_str()) {
                return Err(spec_err(
                    field(key),
                    "unknown field; known fields: kind, id, library, sha256, config".into(),
                ));
            }
        }
        let string = |f: &str, required: bool| -> Result<Option<String>, PluginError> {
            match map.get(f) {
                None | Some(Value::Null) if !required => Ok(None),
                None | Some(Value::Null) => Err(spec_err(field(f), "missing".into())),
                Some(Value::String(s)) => Ok(Some(s.clone())),
                Some(other) => Err(spec_err(
                    field(f),
                    format!("expected a string, found {}", kind_of(other)),
                )),
            }
        };
        if let Some(k) = string("kind", false)? {
            if k != kind_key {
                return Err(spec_err(
                    field("kind"),
                    format!("is \"{k}\" but the entry is listed under \"{kind_key}\""),
                ));
            }
        }
        let id = string("id", true)?.expect("required");
        if id.is_empty() {
            return Err(spec_err(field("id"), "must not be empty".into()));
        }
        Ok(PluginSpec {
            kind,
            id,
            library: string("library", false)?,
            sha256: string("sha256", false)?,
            config: map.get("config").cloned().unwrap_or(Value::Null),
        })
    }

    /// Reads a whole `plugins` table (an object keyed by kind).
    pub fn from_manifest_table(table: &Value) -> Result<Vec<PluginSpec>, PluginError> {
        let Value::Object(map) = table else {
            return Err(PluginError::Spec {
                field: "plugins".into(),
                message: format!(
                    "expected an object keyed by plugin kind, found {}",
                    kind_of(table)
                ),
            });
        };
        map.iter()
            .map(|(k, v)| PluginSpec::from_manifest_entry(k, v))
            .collect()
    }

    /// The pin in lower case, checked to be 64 hex digits.
    pub(crate) fn normalized_pin(&self) -> Result<Option<String>, PluginError> {
        let Some(pin) = &self.sha256 else {
            return Ok(None);
        };
        let lower = pin.trim().to_ascii_lowercase();
        if lower.len() != 64 || !lower.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(PluginError::BadPin {
                kind: self.kind,
                id: self.id.clone(),
                pin: pin.clone(),
            });
        }
        Ok(Some(lower))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn manifest_entries() {
        let spec = PluginSpec::from_manifest_entry(
            "map_builder",
            &json!({"id": "aeronav.hstf", "config": {"meters_per_pixel": 0.5}}),
        )
        .unwrap();
        assert_eq!(spec.kind, PluginKind::MapBuilder);
        assert_eq!(spec.id, "aeronav.hstf");
        assert_eq!(spec.config, json!({"meters_per_pixel": 0.5}));

        let cases = [
            ("mapper", json!({"id": "x"}), "plugin specification `plugins.mapper`: unknown plugin kind"),
            ("decision", json!({"config": {}}), "`plugins.decision.id`: missing"),
            ("decision", json!({"id": 3}), "`plugins.decision.id`: expected a string, found a number"),
            ("decision", json!({"id": "a", "kind": "map_builder"}), "`plugins.decision.kind`: is \"map_builder\" but the entry is listed under \"decision\""),
            ("decision", json!({"id": "a", "lib": "x"}), "`plugins.decision.lib`: unknown field"),
            ("decision", json!("aeronav.pnaq"), "`plugins.decision`: expected an object, found a string"),
        ];
        for (key, entry, expected) in cases {
            let err = PluginSpec::from_manifest_entry(key, &entry)
                .unwrap_err()
                .to_string();
            assert!(err.contains(expected), "{entry}: {err}");
        }
    }

    #[test]
    fn serde_form_and_table() {
        let spec: PluginSpec = serde_json::from_value(json!({
            "kind": "action_grouping", "id": "aeronav.action_grouping", "sha256": "AB"
        }))
        .unwrap();
        assert_eq!(spec.kind, PluginKind::ActionGrouping);
        assert!(spec.normalized_pin().is_err(), "too short");
        assert!(serde_json::from_value::<PluginSpec>(
            json!({"kind": "decision", "id": "a", "x": 1})
        )
        .is_err());
        let table =
            json!({"decision": {"id": "aeronav.pnaq"}, "history_cropper": {"id": "aeronav.sta"}});
        let specs = PluginSpec::from_manifest_table(&table).unwrap();
        assert_eq!(specs.len(), 2);
        let pin = "A".repeat(64);
        let mut s = PluginSpec::new(PluginKind::Decision, "x");
        s.sha256 = Some(pin);
        assert_eq!(s.normalized_pin().unwrap().unwrap(), "a".repeat(64));
    }
}
