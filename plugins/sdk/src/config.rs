//! Reading a plugin's JSON configuration with errors that name the field.

use crate::PluginError;
use serde_json::{Map, Value};
use std::cell::RefCell;
use std::collections::BTreeSet;

/// A JSON object being read field by field. Every getter records the field as known;
/// [`Config::finish`] then rejects any field nobody asked for, so a misspelt option is an error
/// instead of a silently ignored default.
pub struct Config<'a> {
    path: String,
    map: Option<&'a Map<String, Value>>,
    known: RefCell<BTreeSet<String>>,
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

impl<'a> Config<'a> {
    /// The top-level configuration: a JSON object, or `null` for "all defaults".
    pub fn new(value: &'a Value) -> Result<Config<'a>, PluginError> {
        Self::at(String::new(), value)
    }

    fn at(path: String, value: &'a Value) -> Result<Config<'a>, PluginError> {
        let map = match value {
            Value::Null => None,
            Value::Object(m) => Some(m),
            other => {
                let field = if path.is_empty() {
                    "(configuration)".to_string()
                } else {
                    path.clone()
                };
                return Err(PluginError::config(
                    field,
                    format!("expected a JSON object, found {}", type_name(other)),
                ));
            }
        };
        Ok(Config {
            path,
            map,
            known: RefCell::new(BTreeSet::new()),
        })
    }

    /// The full dotted path of a field, for messages (`composites[1].repeat`).
    pub fn field_path(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.path)
        }
    }

    /// A configuration error for `key`.
    pub fn error(&self, key: &str, message: impl Into<String>) -> PluginError {
        PluginError::config(self.field_path(key), message)
    }

    /// The raw value of `key` (absent or `null` → `None`), recorded as known.
    pub fn raw(&self, key: &str) -> Option<&'a Value> {
        self.known.borrow_mut().insert(key.to_string());
        self.map.and_then(|m| m.get(key)).filter(|v| !v.is_null())
    }

    pub fn opt_f64(&self, key: &str) -> Result<Option<f64>, PluginError> {
        match self.raw(key) {
            None => Ok(None),
            Some(Value::Number(n)) => {
                let v = n
                    .as_f64()
                    .ok_or_else(|| self.error(key, format!("{n} is not representable as f64")))?;
                if v.is_finite() {
                    Ok(Some(v))
                } else {
                    Err(self.error(key, "expected a finite number"))
                }
            }
            Some(other) => Err(self.error(
                key,
                format!("expected a number, found {}", type_name(other)),
            )),
        }
    }

    pub fn f64(&self, key: &str, default: f64) -> Result<f64, PluginError> {
        Ok(self.opt_f64(key)?.unwrap_or(default))
    }

    /// A number that must satisfy `valid`; `requirement` completes "must be …" in the message.
    pub fn f64_where(
        &self,
        key: &str,
        default: f64,
        requirement: &str,
        valid: impl Fn(f64) -> bool,
    ) -> Result<f64, PluginError> {
        let v = self.f64(key, default)?;
        if valid(v) {
            Ok(v)
        } else {
            Err(self.error(key, format!("must be {requirement}, found {v}")))
        }
    }

    /// A number > 0.
    pub fn positive_f64(&self, key: &str, default: f64) -> Result<f64, PluginError> {
        self.f64_where(key, default, "> 0", |v| v > 0.0)
    }

    pub fn opt_u64(&self, key: &str) -> Result<Option<u64>, PluginError> {
        match self.raw(key) {
            None => Ok(None),
            Some(Value::Number(n)) => match n.as_u64() {
                Some(v) => Ok(Some(v)),
                None => Err(self.error(key, format!("expected a non-negative integer, found {n}"))),
            },
            Some(other) => Err(self.error(
                key,
                format!(
                    "expected a non-negative integer, found {}",
                    type_name(other)
                ),
            )),
        }
    }

    pub fn usize(&self, key: &str, default: usize) -> Result<usize, PluginError> {
        match self.opt_u64(key)? {
            None => Ok(default),
            Some(v) => usize::try_from(v).map_err(|_| self.error(key, format!("{v} is too large"))),
        }
    }

    /// An integer within `min..=max`.
    pub fn usize_in(
        &self,
        key: &str,
        default: usize,
        min: usize,
        max: usize,
    ) -> Result<usize, PluginError> {
        let v = self.usize(key, default)?;
        if (min..=max).contains(&v) {
            Ok(v)
        } else {
            Err(self.error(key, format!("must be in {min}..={max}, found {v}")))
        }
    }

    pub fn bool(&self, key: &str, default: bool) -> Result<bool, PluginError> {
        match self.raw(key) {
            None => Ok(default),
            Some(Value::Bool(b)) => Ok(*b),
            Some(other) => Err(self.error(
                key,
                format!("expected true or false, found {}", type_name(other)),
            )),
        }
    }

    pub fn opt_str(&self, key: &str) -> Result<Option<&'a str>, PluginError> {
        match self.raw(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.as_str())),
            Some(other) => Err(self.error(
                key,
                format!("expected a string, found {}", type_name(other)),
            )),
        }
    }

    /// One of a fixed set of strings.
    pub fn choice<'c>(
        &self,
        key: &str,
        choices: &[&'c str],
        default: &'c str,
    ) -> Result<&'c str, PluginError> {
        match self.opt_str(key)? {
            None => Ok(default),
            Some(s) => choices.iter().copied().find(|c| *c == s).ok_or_else(|| {
                self.error(
                    key,
                    format!("expected one of {}, found \"{s}\"", quoted_list(choices)),
                )
            }),
        }
    }

    /// An array of finite numbers.
    pub fn opt_f64_array(&self, key: &str) -> Result<Option<Vec<f64>>, PluginError> {
        let Some(value) = self.raw(key) else {
            return Ok(None);
        };
        let Value::Array(items) = value else {
            return Err(self.error(
                key,
                format!("expected an array of numbers, found {}", type_name(value)),
            ));
        };
        items
            .iter()
            .enumerate()
            .map(|(i, item)| match item.as_f64() {
                Some(v) if v.is_finite() => Ok(v),
                _ => Err(PluginError::config(
                    format!("{}[{i}]", self.field_path(key)),
                    format!("expected a finite number, found {}", type_name(item)),
                )),
            })
            .collect::<Result<Vec<f64>, _>>()
            .map(Some)
    }

    /// A nested object.
    pub fn opt_object(&self, key: &str) -> Result<Option<Config<'a>>, PluginError> {
        match self.raw(key) {
            None => Ok(None),
            Some(v) => Config::at(self.field_path(key), v).map(Some),
        }
    }

    /// An array whose items are read with `read`, each with its own path (`key[i]`).
    pub fn opt_array<T>(
        &self,
        key: &str,
        mut read: impl FnMut(&str, &'a Value) -> Result<T, PluginError>,
    ) -> Result<Option<Vec<T>>, PluginError> {
        let Some(value) = self.raw(key) else {
            return Ok(None);
        };
        let Value::Array(items) = value else {
            return Err(self.error(
                key,
                format!("expected an array, found {}", type_name(value)),
            ));
        };
        items
            .iter()
            .enumerate()
            .map(|(i, item)| read(&format!("{}[{i}]", self.field_path(key)), item))
            .collect::<Result<Vec<T>, _>>()
            .map(Some)
    }

    /// An array of objects, each read as a nested [`Config`] (call `finish` on each).
    pub fn opt_object_array(&self, key: &str) -> Result<Option<Vec<Config<'a>>>, PluginError> {
        self.opt_array(key, |path, item| Config::at(path.to_string(), item))
    }

    /// Rejects fields that no getter asked for.
    pub fn finish(self) -> Result<(), PluginError> {
        let Some(map) = self.map else {
            return Ok(());
        };
        let known = self.known.into_inner();
        if let Some(unknown) = map.keys().find(|k| !known.contains(k.as_str())) {
            let names: Vec<&str> = known.iter().map(|s| s.as_str()).collect();
            let field = if self.path.is_empty() {
                unknown.clone()
            } else {
                format!("{}.{unknown}", self.path)
            };
            return Err(PluginError::config(
                field,
                format!("unknown field; known fields: {}", names.join(", ")),
            ));
        }
        Ok(())
    }
}

fn quoted_list(items: &[&str]) -> String {
    items
        .iter()
        .map(|c| format!("\"{c}\""))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn defaults_values_and_field_named_errors() {
        let v = json!({"mpp": 0.5, "mode": "fast", "n": 3, "flag": true});
        let c = Config::new(&v).unwrap();
        assert_eq!(c.positive_f64("mpp", 1.0).unwrap(), 0.5);
        assert_eq!(c.f64("absent", 2.5).unwrap(), 2.5);
        assert_eq!(c.choice("mode", &["fast", "slow"], "slow").unwrap(), "fast");
        assert_eq!(c.usize_in("n", 1, 1, 4).unwrap(), 3);
        assert!(c.bool("flag", false).unwrap());
        c.finish().unwrap();

        let v = json!({"mpp": -1, "mode": "warp", "n": 9, "flag": 1, "typo": 0});
        let c = Config::new(&v).unwrap();
        assert_eq!(
            c.positive_f64("mpp", 1.0).unwrap_err().to_string(),
            "invalid configuration: field `mpp`: must be > 0, found -1"
        );
        assert_eq!(
            c.choice("mode", &["fast", "slow"], "slow").unwrap_err().to_string(),
            "invalid configuration: field `mode`: expected one of \"fast\", \"slow\", found \"warp\""
        );
        assert!(c
            .usize_in("n", 1, 1, 4)
            .unwrap_err()
            .to_string()
            .contains("must be in 1..=4, found 9"));
        assert!(c
            .bool("flag", false)
            .unwrap_err()
            .to_string()
            .contains("expected true or false, found a number"));
        let err = c.finish().unwrap_err().to_string();
        assert_eq!(
            err,
            "invalid configuration: field `typo`: unknown field; known fields: flag, mode, mpp, n"
        );
    }

    #[test]
    fn nested_paths_are_reported() {
        let v = json!({"items": [{"repeat": 2}, {"repeat": "x"}]});
        let c = Config::new(&v).unwrap();
        let items = c.opt_object_array("items").unwrap().unwrap();
        assert_eq!(items[0].usize("repeat", 0).unwrap(), 2);
        let err = items[1].usize("repeat", 0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid configuration: field `items[1].repeat`: expected a non-negative integer, found a string"
        );
        assert!(Config::new(&json!([1])).is_err());
        assert!(Config::new(&Value::Null).unwrap().finish().is_ok());
    }
}
